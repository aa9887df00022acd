"""`uscal bench soak` and `uscal bench console-fuzz`: long-running resource use, and junk on
the service console.

soak: back-to-back simulated calibrations in one daemon process (MCU on a pty, Zenoh on
loopback, SQLite), with RSS, open file descriptors and threads at the start, after each
calibration and at the end. console-fuzz: random bytes and random command lines through the
console's line editor and command dispatcher; any exception is a crash.
"""

from __future__ import annotations

import asyncio
import os
import random
import string
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from uscal.daemon.sim.stack import build_sim_stack, loopback_sim_config, running_sim


def _resources() -> dict[str, float]:
    status = Path("/proc/self/status").read_text()
    fields = dict(line.split(":", 1) for line in status.splitlines() if ":" in line)
    return {
        "rss_mb": int(fields["VmRSS"].split()[0]) / 1024.0,
        "fds": len(os.listdir("/proc/self/fd")),
        "threads": int(fields["Threads"]),
        "python_threads": threading.active_count(),
    }


async def _soak(calibrations: int, points: int) -> dict[str, Any]:
    from uscal.daemon.sim.rig import operate

    with tempfile.TemporaryDirectory(prefix="uscal-soak-") as tmp:
        samples = []
        published = 0
        started = time.monotonic()
        async with running_sim(Path(tmp), points, quality={"bootstrap": 50}) as stack:
            await asyncio.sleep(0.2)
            samples.append(_resources())
            for _ in range(calibrations):
                stack.rig.world.needle = 0
                published += await operate(stack.rig, points)
                samples.append(_resources())
        return {
            "calibrations": calibrations,
            "published": published,
            "seconds": time.monotonic() - started,
            "start": samples[0],
            "after_first": samples[1] if len(samples) > 1 else None,
            "end": samples[-1],
            "rss_growth_mb_after_first": samples[-1]["rss_mb"]
            - samples[min(1, len(samples) - 1)]["rss_mb"],
            "fd_growth": samples[-1]["fds"] - samples[0]["fds"],
            "thread_growth": samples[-1]["threads"] - samples[0]["threads"],
            "malloc": stack.daemon.malloc,
            "threads_after_first": samples[min(1, len(samples) - 1)]["threads"],
            "rss_mb_series": [round(s["rss_mb"], 1) for s in samples],
            "threads_series": [s["threads"] for s in samples],
        }


def soak(calibrations: int, points: int = 8) -> dict[str, Any]:
    return asyncio.run(_soak(calibrations, points))


WORDS = [
    "help", "status", "calibration", "history", "points", "log", "hw", "version", "lock",
    "start", "capture", "finish", "abort", "verify", "rollback", "set", "rig-id", "1234",
]  # fmt: skip


def _random_line(rng: random.Random) -> bytes:
    kind = rng.random()
    if kind < 0.3:
        return rng.randbytes(rng.randint(0, 300)) + b"\r"
    if kind < 0.6:
        words = [rng.choice(WORDS) for _ in range(rng.randint(1, 4))]
        if rng.random() < 0.3:
            words.append("".join(rng.choice(string.printable) for _ in range(rng.randint(1, 40))))
        return " ".join(words).encode() + rng.choice([b"\r", b"\n", b"\r\n"])
    if kind < 0.8:
        return bytes(rng.choice(b"\x03\x08\x7f\x15\x1b[A\t\x00\xff") for _ in range(8)) + b"\r"
    return ("x" * rng.randint(150, 5000)).encode() + b"\r"


async def _console_fuzz(lines: int, seed: int) -> dict[str, Any]:
    """Lines through a console bound to a real daemon on the simulated rig (no port)."""
    from uscal.daemon.console_line import Cancelled, Line, LineError

    rng = random.Random(seed)
    with tempfile.TemporaryDirectory(prefix="uscal-fuzz-") as tmp:
        # A low lockout so the fuzzer also exercises locked and unlocked paths.
        config = loopback_sim_config(Path(tmp)).replace(
            "console", lockout_s=1.0, max_lines_per_s=10_000
        )
        stack = build_sim_stack(config, Path(tmp), 6)
        console = stack.console  # not started: lines go straight to its editor and dispatcher
        crashes, first, counts = 0, "", {"lines": 0, "errors": 0, "cancelled": 0}
        started = time.monotonic()
        try:
            for _ in range(lines):
                _, events = console.editor.feed(_random_line(rng))
                for ev in events:
                    try:
                        if isinstance(ev, Line):
                            counts["lines"] += 1
                            await console._dispatch(ev.text)
                        elif isinstance(ev, LineError):
                            counts["errors"] += 1
                        elif isinstance(ev, Cancelled):
                            counts["cancelled"] += 1
                    except Exception as exc:
                        crashes += 1
                        first = first or f"{type(exc).__name__}: {exc} on {ev!r}"
        finally:
            stack.close()
        return {
            "inputs": lines,
            "seed": seed,
            "crashes": crashes,
            "first_crash": first,
            "seconds": time.monotonic() - started,
            **counts,
        }


def console_fuzz(lines: int, seed: int = 1) -> dict[str, Any]:
    return asyncio.run(_console_fuzz(lines, seed))
