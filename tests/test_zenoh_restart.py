"""The Zenoh router the daemon talks to restarts: the calibration is back within 2 s."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import zenoh

from tests.conftest import free_port, running_sim
from uscal.client import SignatureError, fetch, load_public_key
from uscal.daemon.sim.rig import operate

ROUTER = """
import json, sys, time, zenoh
conf = {"mode": "router", "listen": {"endpoints": [sys.argv[1]]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}}}
session = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
print("up", flush=True)
time.sleep(3600)
"""


def _router(endpoint: str) -> subprocess.Popen[str]:
    proc = subprocess.Popen(
        [sys.executable, "-c", ROUTER, endpoint], stdout=subprocess.PIPE, text=True
    )
    assert proc.stdout is not None and proc.stdout.readline().strip() == "up"
    return proc


def _robot_fetch(endpoint: str, rig_id: str, key: Any) -> dict[str, Any] | None:
    conf = {
        "mode": "client",
        "connect": {"endpoints": [endpoint]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }
    try:
        session = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
    except zenoh.ZError:
        return None
    try:
        return fetch(session, rig_id, key, timeout=0.5)
    except SignatureError:
        return None
    finally:
        session.close()


@pytest.mark.slow
def test_calibration_is_back_within_2_s_of_a_router_restart(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = _router(endpoint)

    async def scenario() -> float:
        nonlocal router
        async with running_sim(tmp_path, points=6, zenoh={"connect": [endpoint]}) as r:
            assert await operate(r.rig, 6)
            key = load_public_key(r.config.store.signing_key_path.with_suffix(".pub"))
            rig_id = r.config.rig.id
            assert await asyncio.to_thread(_robot_fetch, endpoint, rig_id, key) is not None
            router.kill()
            router.wait()
            await asyncio.sleep(4.0)  # an outage long enough for zenoh's back-off to grow
            router = _router(endpoint)
            back = time.monotonic()
            while time.monotonic() - back < 10.0:
                got = await asyncio.to_thread(_robot_fetch, endpoint, rig_id, key)
                if got is not None:
                    assert got["id"] == r.daemon.last_calibration["id"]  # type: ignore[index]
                    return time.monotonic() - back
                await asyncio.sleep(0.05)
            raise AssertionError("the calibration did not come back within 10 s")

    try:
        recovery = asyncio.run(scenario())
    finally:
        router.kill()
    print(f"calibration back {recovery:.2f} s after the router restart")
    assert recovery < 2.0, f"back after {recovery:.2f} s"
