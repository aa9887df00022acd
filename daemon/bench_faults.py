"""`uscal bench faults --kills N`: kill -9 of `uscal sim` at random moments, then a restart.

Each round starts a simulated calibration in a fresh state folder, kills the process with
SIGKILL after a random delay (anywhere from start-up to after the publish), then checks the
database: `PRAGMA integrity_check`, every pair the daemon had acknowledged (logged
"captured") is stored, every stored calibration is complete, carries a valid signature and
closed its session (none half done).
A restart on the same folder must then resume (or start) and publish.
"""

from __future__ import annotations

import json
import random
import re
import signal
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from uscal.client import SignatureError, load_public_key, verify
from uscal.daemon.sim.stack import free_port


def _sim(state: Path, port: int, *extra: str) -> list[str]:
    cli = [sys.executable, "-m", "uscal.daemon.cli", "sim", "--points", "8"]
    return [*cli, "--listen", f"tcp/127.0.0.1:{port}", "--state-dir", str(state), *extra]


def check_state(state: Path, acknowledged: int) -> dict[str, Any]:
    db = sqlite3.connect(state / "uscal.db")
    try:
        integrity = db.execute("PRAGMA integrity_check").fetchone()[0]
        stored = db.execute("SELECT COUNT(*) FROM pairs").fetchone()[0]
        payloads = [json.loads(p) for (p,) in db.execute("SELECT payload FROM calibrations")]
        # Half done: a calibration stored while its session is still open (a restart would
        # resume a session that was already published).
        half_done = db.execute(
            "SELECT COUNT(*) FROM calibrations c JOIN sessions s ON s.id = c.session_id "
            "WHERE s.ended IS NULL OR s.outcome IS NOT c.id"
        ).fetchone()[0]
    finally:
        db.close()
    bad = 0
    if payloads:
        key = load_public_key(state / "signing.pub")
        for payload in payloads:
            try:
                verify(payload, key)
            except SignatureError:
                bad += 1
    return {
        "integrity_ok": integrity == "ok",
        "lost_pairs": max(0, acknowledged - stored),
        "bad_calibrations": bad,
        "half_done": half_done,
    }


def one_kill(rng: random.Random) -> dict[str, Any]:
    port = free_port()
    with tempfile.TemporaryDirectory(prefix="uscal-kill-") as tmp:
        state = Path(tmp)
        proc = subprocess.Popen(
            _sim(state, port), stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True
        )
        lines: list[str] = []
        reader = threading.Thread(
            target=lambda: lines.extend(iter(proc.stderr.readline, "")),  # type: ignore[union-attr]
            daemon=True,
        )
        reader.start()
        delay = rng.uniform(0.5, 12.0)  # a sim session publishes after about 10 s
        time.sleep(delay)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        reader.join(timeout=5)
        acknowledged = sum(bool(re.search(r"captured: pair \d+/8 stored", ln)) for ln in lines)
        result: dict[str, Any] = {"kill_after_s": delay, "acknowledged": acknowledged}
        if not (state / "uscal.db").exists():
            result |= {"integrity_ok": True, "lost_pairs": 0, "bad_calibrations": 0, "half_done": 0}
        else:
            result |= check_state(state, acknowledged)
        t0 = time.monotonic()
        again = subprocess.run(
            _sim(state, port, "--json"), capture_output=True, text=True, timeout=300
        )
        result["restart_published"] = again.returncode == 0
        result["restart_s"] = time.monotonic() - t0
        result["resumed"] = "resumed session" in again.stderr
        return result


def faults(kills: int, seed: int = 1) -> dict[str, Any]:
    rng = random.Random(seed)
    rounds = [one_kill(rng) for _ in range(kills)]
    survived = [
        r
        for r in rounds
        if r["integrity_ok"] and not r["lost_pairs"] and not r["bad_calibrations"]
        and not r["half_done"] and r["restart_published"]
    ]  # fmt: skip
    return {
        "kills": kills,
        "survived": len(survived),
        "lost_pairs": sum(r["lost_pairs"] for r in rounds),
        "integrity_failures": sum(not r["integrity_ok"] for r in rounds),
        "bad_calibrations": sum(r["bad_calibrations"] for r in rounds),
        "half_done": sum(r["half_done"] for r in rounds),
        "restarts_published": sum(r["restart_published"] for r in rounds),
        "resumed_sessions": sum(r["resumed"] for r in rounds),
        "acknowledged_pairs": sum(r["acknowledged"] for r in rounds),
        "restart_s_median": sorted(r["restart_s"] for r in rounds)[len(rounds) // 2],
        "rounds": rounds,
    }
