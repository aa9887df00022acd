"""`uscal bench recovery`: each device fault once on the simulated rig, with its recovery time.

- camera_lost: the depth camera's cable comes out in the middle of a capture's frames.
- mcu_unplugged: the rig board's USB cable comes out while the sink drains for a capture.
- frozen_feed: the US machine's freeze button is on during a capture.
- router_restart: the Zenoh router the daemon connects to is killed, then restarted.
- disk_full: the state directory's filesystem fills up (a small tmpfs, mounted in a private
  user and mount namespace with `unshare`, so no privileges are needed).

Each scenario returns what it observed (LEDs, messages, faults, pairs, times); the tests in
`tests/faults/` assert on those, and `survived` sums them up for the benchmark. Times are
measured from the moment the fault is injected or removed to the moment the daemon reports it.
"""

from __future__ import annotations

import asyncio
import errno
import json
import sqlite3
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

from uscal.client import SignatureError, fetch, load_public_key
from uscal.daemon.sim.rig import operate, press
from uscal.daemon.sim.stack import SimStack, free_port, running_sim
from uscal.firmware_bridge.firmware import messages as m

ROUTER = """
import json, sys, time, zenoh
conf = {"mode": "router", "listen": {"endpoints": [sys.argv[1]]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}}}
session = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
print("up", flush=True)
time.sleep(3600)
"""
TINY_FS_MB = 4


def _led(pattern: int | None) -> str:
    return "none" if pattern is None else m.LED_NAMES[pattern]


async def _until(condition: Callable[[], bool], timeout: float) -> float | None:
    """Seconds until `condition` holds, polled every 10 ms; None if it never did."""
    start = time.monotonic()
    while time.monotonic() - start < timeout:
        if condition():
            return time.monotonic() - start
        await asyncio.sleep(0.01)
    return None


def _pairs(stack: SimStack) -> int:
    s = stack.daemon.session
    return 0 if s is None else len(s.pair_ids)


def fetch_current(endpoint: str, rig_id: str, key: Any) -> dict[str, Any] | None:
    """A robot's view: connect to `endpoint`, get the current calibration, verify it."""
    conf = {
        "mode": "client",
        "connect": {"endpoints": [endpoint]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }
    try:
        session: Any = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
    except zenoh.ZError:
        return None
    try:
        return fetch(session, rig_id, key, timeout=0.5)
    except SignatureError:
        return None
    finally:
        session.close()


async def camera_lost(state: Path) -> dict[str, Any]:
    async with running_sim(state, points=6) as r:
        rig, daemon = r.rig, r.daemon
        started = _led(await press(rig, m.BUTTON_CALIBRATE))
        rig.world.needle = 0
        first = _led(await press(rig, m.BUTTON_CAPTURE))
        rig.world.needle = 1
        rig.camera.unplug_after = 2  # out after 2 of the capture's frames
        lost = _led(await press(rig, m.BUTTON_CAPTURE))
        out: dict[str, Any] = {
            "session": started,
            "first_capture": first,
            "lost_capture": lost,
            "message": daemon.last_message,
            "fault": daemon.faults.get("camera"),
            "state_while_lost": str(daemon.state),
            "pairs_kept": _pairs(r),
        }
        refused = _led(await press(rig, m.BUTTON_CAPTURE))
        out |= {"capture_while_lost": refused, "refusal": daemon.last_message}
        rig.camera.connected = True
        out["recovery_s"] = await _until(lambda: "camera" not in daemon.faults, 10.0)
        out["state_after"] = str(daemon.state)
        out["next_capture"] = _led(await press(rig, m.BUTTON_CAPTURE))
        out["pairs_end"] = _pairs(r)
    out["survived"] = (
        out["lost_capture"] == "fault"
        and out["pairs_kept"] == 1
        and out["recovery_s"] is not None
        and out["next_capture"] == "ok"
        and out["pairs_end"] == 2
    )
    return out


async def mcu_unplugged(state: Path) -> dict[str, Any]:
    async with running_sim(state, points=6, sim={"pump_s": 3.0}) as r:
        rig, daemon = r.rig, r.daemon
        started = _led(await press(rig, m.BUTTON_CALIBRATE))
        rig.sink.set_pump(m.PUMP_FILL)  # water in the sink: the capture must drain first
        await asyncio.sleep(1.0)
        rig.sink.set_pump(m.PUMP_STOP)
        rig.world.needle = 0
        rig.mcu.press(m.BUTTON_CAPTURE, 0.06)
        draining = await _until(lambda: rig.mcu.hal.pump == m.PUMP_DRAIN, 5.0) is not None
        await asyncio.sleep(0.2)  # the drain command's ACK reaches the host: now it waits
        out: dict[str, Any] = {
            "session": started,
            "draining": draining,
            "state_when_unplugged": str(daemon.state),
        }
        rig.mcu.unplug()  # the USB cable comes out while the sink drains
        out["detect_s"] = await _until(lambda: "rig board was lost" in daemon.last_message, 10.0)
        out |= {
            "message": daemon.last_message,
            "fault": daemon.faults.get("mcu"),
            "state_while_lost": str(daemon.state),
            "pairs_kept": _pairs(r),
            "heartbeat_timeout_s": r.config.mcu.heartbeat_timeout_s,
        }
        rig.mcu.plug()
        out["recovery_s"] = await _until(
            lambda: daemon.state == "collecting" and not daemon.faults, 10.0
        )
        out["next_capture"] = _led(await press(rig, m.BUTTON_CAPTURE))
        out["pairs_end"] = _pairs(r)
    out["survived"] = (
        out["detect_s"] is not None
        and out["pairs_kept"] == 0
        and out["recovery_s"] is not None
        and out["next_capture"] == "ok"
        and out["pairs_end"] == 1
    )
    return out


async def frozen_feed(state: Path) -> dict[str, Any]:
    async with running_sim(state, points=6) as r:
        rig, daemon = r.rig, r.daemon
        started = _led(await press(rig, m.BUTTON_CALIBRATE))
        rig.world.needle = 0
        first = _led(await press(rig, m.BUTTON_CAPTURE))
        rig.ultrasound.frozen = True
        rig.world.needle = 1
        t0 = time.monotonic()
        frozen = _led(await press(rig, m.BUTTON_CAPTURE))
        out: dict[str, Any] = {
            "session": started,
            "first_capture": first,
            "frozen_capture": frozen,
            "refused_after_s": time.monotonic() - t0,
            "message": daemon.last_message,
            "faults": dict(daemon.faults),
            "state_while_frozen": str(daemon.state),
            "pairs_kept": _pairs(r),
        }
        rig.ultrasound.frozen = False
        t0 = time.monotonic()
        out["next_capture"] = _led(await press(rig, m.BUTTON_CAPTURE))
        out["recovery_s"] = time.monotonic() - t0  # the next capture after unfreezing
        out["pairs_end"] = _pairs(r)
    out["survived"] = (
        out["frozen_capture"] == "error"
        and not out["faults"]
        and out["pairs_kept"] == 1
        and out["next_capture"] == "ok"
        and out["pairs_end"] == 2
    )
    return out


def _router(endpoint: str) -> subprocess.Popen[str]:
    proc = subprocess.Popen(
        [sys.executable, "-c", ROUTER, endpoint], stdout=subprocess.PIPE, text=True
    )
    if proc.stdout is None or proc.stdout.readline().strip() != "up":
        proc.kill()
        raise RuntimeError("the Zenoh router did not start")
    return proc


async def router_restart(state: Path, outage_s: float = 4.0) -> dict[str, Any]:
    """The outage is long enough for zenoh's reconnect back-off to grow."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = _router(endpoint)
    try:
        async with running_sim(state, points=6, zenoh={"connect": [endpoint]}) as r:
            published = await operate(r.rig, 6)
            key = load_public_key(r.config.store.signing_key_path.with_suffix(".pub"))
            rig_id = r.config.rig.id
            before = await asyncio.to_thread(fetch_current, endpoint, rig_id, key)
            router.kill()
            router.wait()
            await asyncio.sleep(outage_s)
            restarted = time.monotonic()
            router = _router(endpoint)
            back = time.monotonic()  # the router says it is up
            got = None
            while got is None and time.monotonic() - back < 10.0:
                got = await asyncio.to_thread(fetch_current, endpoint, rig_id, key)
                if got is None:
                    await asyncio.sleep(0.05)
            recovery = time.monotonic() - back if got is not None else None
            current = r.daemon.last_calibration
    finally:
        router.kill()
        router.wait()
    out = {
        "published": published,
        "fetched_before": before is not None,
        "outage_s": outage_s,
        "router_start_s": back - restarted,
        "recovery_s": recovery,  # from the router being up to a robot's verified fetch
        "same_calibration": got is not None and current is not None and got["id"] == current["id"],
    }
    out["survived"] = bool(published and out["fetched_before"] and out["same_calibration"])
    return out


def _fill(directory: Path) -> Path:
    """Write a file until the filesystem has no space left; returns it (delete to free)."""
    filler = directory / "filler"
    size = 1 << 16
    with open(filler, "wb", buffering=0) as f:
        while size:
            try:
                f.write(b"\xff" * size)
            except OSError as exc:
                if exc.errno != errno.ENOSPC:
                    raise
                size //= 2  # what is left is smaller than this
    return filler


async def disk_full(state: Path) -> dict[str, Any]:
    """`state` must be a small filesystem of its own (see `in_tiny_fs`)."""
    acked: list[int] = []
    out: dict[str, Any] = {}
    async with running_sim(
        state, points=6, store={"min_free_mb": 1.0}, session={"min_points": 5}
    ) as r:
        rig, daemon = r.rig, r.daemon
        daemon.listeners.append(
            lambda ev: acked.append(ev["pair_id"]) if ev["kind"] == "captured" else None
        )
        endpoint = r.config.zenoh.listen[0]
        key = load_public_key(r.config.store.signing_key_path.with_suffix(".pub"))
        out["first_published"] = await operate(rig, 6)
        first = daemon.last_calibration["id"] if daemon.last_calibration else None

        # 1. Full with no session open: new sessions are refused, the calibration is served.
        filler = _fill(state)
        out["detect_s"] = await _until(lambda: "store" in daemon.faults, 10.0)
        await _until(lambda: rig.mcu.led == m.LED_FAULT, 5.0)
        out["fault"] = daemon.faults.get("store")
        out["state_full"] = str(daemon.state)
        out["new_session"] = _led(await press(rig, m.BUTTON_CALIBRATE))
        out["new_session_message"] = daemon.last_message
        served = await asyncio.to_thread(fetch_current, endpoint, r.config.rig.id, key)
        out["served_while_full"] = served is not None and served["id"] == first
        filler.unlink()
        out["recovery_s"] = await _until(lambda: "store" not in daemon.faults, 10.0)
        await _until(lambda: rig.mcu.led == m.LED_IDLE, 5.0)

        # 2. Full with a session open: pairs, the calibration and an abort are not stored,
        # and what was stored stays.
        out["second_session"] = _led(await press(rig, m.BUTTON_CALIBRATE))
        needle = 0
        while _pairs(r) < 5 and needle < 15:
            rig.world.needle = needle
            await press(rig, m.BUTTON_CAPTURE)
            needle += 1
        out["pairs_before_full"] = _pairs(r)
        filler = _fill(state)
        await _until(lambda: "store" in daemon.faults and rig.mcu.led == m.LED_FAULT, 10.0)
        rig.world.needle = needle
        out["capture_full"] = _led(await press(rig, m.BUTTON_CAPTURE))
        out["capture_full_message"] = daemon.last_message
        await daemon.finish()
        out["finish_full_message"] = daemon.last_message
        out["current_after_finish"] = daemon.last_calibration["id"] == first  # type: ignore[index]
        daemon.abort("by the disk-full scenario")
        out["abort_full_message"] = daemon.last_message
        out["pairs_while_full"] = _pairs(r)
        out["session_open"] = daemon.session is not None
        filler.unlink()
        out["recovery_open_s"] = await _until(lambda: "store" not in daemon.faults, 10.0)
        out["second_published"] = await operate(rig, 6, resumed_pairs=out["pairs_while_full"])
        out["new_current"] = daemon.last_calibration is not None and (
            daemon.last_calibration["id"] != first
        )
    with sqlite3.connect(state / "uscal.db") as db:
        out["integrity"] = db.execute("PRAGMA integrity_check").fetchone()[0]
        stored = {pid for (pid,) in db.execute("SELECT id FROM pairs")}
    out["acknowledged"] = len(acked)
    out["lost_pairs"] = len(set(acked) - stored)
    out["survived"] = bool(
        out["detect_s"] is not None
        and out["new_session"] == "error"
        and out["served_while_full"]
        and out["recovery_s"] is not None
        and out["capture_full"] == "fault"  # the store's fault, shown on the LED
        and out["current_after_finish"]
        and out["pairs_while_full"] == out["pairs_before_full"]
        and out["second_published"]
        and out["integrity"] == "ok"
        and out["lost_pairs"] == 0
    )
    return out


def in_tiny_fs(size_mb: int = TINY_FS_MB) -> dict[str, Any]:
    """Run `disk_full` in a child process on a tmpfs of `size_mb` in its own mount namespace.

    Returns its result, or {"skipped": why} where this kernel or container does not allow
    unprivileged user namespaces (the scenario then cannot mount a filesystem of its own).
    """
    with tempfile.TemporaryDirectory(prefix="uscal-tinyfs-") as tmp:
        script = f'mount -t tmpfs -o size={size_mb}m uscal-state "$1" && exec "$2" -m "$3" "$1"'
        probe = subprocess.run(
            ["unshare", "--user", "--map-root-user", "--mount", "true"],
            capture_output=True,
            text=True,
        )
        if probe.returncode != 0:
            return {
                "skipped": f"unshare --user --mount is not allowed here: {probe.stderr.strip()}"
            }
        proc = subprocess.run(
            ["unshare", "--user", "--map-root-user", "--mount", "sh", "-c", script, "sh",
             tmp, sys.executable, __name__],
            capture_output=True,
            text=True,
            timeout=300,
        )  # fmt: skip
        if proc.returncode != 0:
            raise RuntimeError(f"the disk-full scenario failed:\n{proc.stderr[-4000:]}")
        result: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
        result["tiny_fs_mb"] = size_mb
        return result


SCENARIOS = {
    "camera_lost": camera_lost,
    "mcu_unplugged": mcu_unplugged,
    "frozen_feed": frozen_feed,
    "router_restart": router_restart,
}


def recovery() -> dict[str, Any]:
    """Every scenario once, each in a fresh state folder."""
    results: dict[str, Any] = {}
    for name, scenario in SCENARIOS.items():
        with tempfile.TemporaryDirectory(prefix=f"uscal-{name}-") as tmp:
            results[name] = asyncio.run(scenario(Path(tmp)))
    results["disk_full"] = in_tiny_fs()
    return results


if __name__ == "__main__":  # the child of `in_tiny_fs`, inside its namespace
    print(json.dumps(asyncio.run(disk_full(Path(sys.argv[1]))), default=str))
