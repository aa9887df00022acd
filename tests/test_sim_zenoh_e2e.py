"""`uscal sim` as a subprocess; plain eclipse-zenoh sessions (not uscal code) receive the result."""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from uscal.daemon.sim.world import make_world

SCHEMA = Path(__file__).parent.parent / "daemon" / "schemas" / "calibration.schema.json"


def _sim_command(port: int, *extra: str) -> list[str]:
    """`uscal sim --points 10` on a loopback port, as the README's quick start runs it."""
    cli = [sys.executable, "-m", "uscal.daemon.cli", "sim", "--points", "10"]
    return [*cli, "--listen", f"tcp/127.0.0.1:{port}", *extra]


def _session(port: int) -> zenoh.Session:
    conf = {
        "mode": "peer",
        "connect": {"endpoints": [f"tcp/127.0.0.1:{port}"]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }
    return zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))


@pytest.mark.slow
def test_sim_publishes_to_subscriber_and_late_joiner_gets_it(tmp_path: Path, port: int) -> None:
    seed = 7
    proc = subprocess.Popen(
        _sim_command(
            port,
            *("--seed", str(seed), "--serve", "--json", "--rig-id", "test-rig"),
            *("--state-dir", str(tmp_path / "state")),
        ),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    key = "uscal/test-rig/calibration"
    received: queue.Queue[dict] = queue.Queue()
    first = second = None
    try:
        deadline = time.monotonic() + 20
        while True:  # the daemon's listener comes up within a second or so
            first = _session(port)
            if list(first.liveliness().get("uscal/test-rig/alive", timeout=1.0)):
                break
            first.close()
            assert time.monotonic() < deadline, "daemon never came up"
            assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
        first.declare_subscriber(key, lambda s: received.put(json.loads(s.payload.to_bytes())))
        payload = received.get(timeout=120)
        assert payload["schema"] == "uscal.calibration/1"
        assert payload["rig_id"] == "test-rig"

        second = _session(port)
        replies = [r.ok for r in second.get(key, timeout=5.0) if r.ok is not None]
        assert len(replies) == 1
        fetched = json.loads(replies[0].payload.to_bytes())
        assert fetched == payload
        by_id = [
            r.ok for r in second.get(f"{key}/{payload['id']}", timeout=5.0) if r.ok is not None
        ]
        assert json.loads(by_id[0].payload.to_bytes())["id"] == payload["id"]

        world = make_world(seed, points=30)
        errors = world.mapping_error_mm(np.array(payload["T_camera_from_image"]))
        assert float(np.sqrt((errors**2).mean())) < 1.0  # mm over the whole image
        assert np.allclose(payload["T_camera_from_probe"], world.T_camera_from_probe)
        assert payload["bracket_holes"] == {"camera": world.holes[0], "probe": world.holes[1]}

        import jsonschema

        jsonschema.validate(payload, json.loads(SCHEMA.read_text()))
    finally:
        for s in (first, second):
            if s is not None:
                s.close()
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    line = json.loads(out.strip().splitlines()[-1])
    assert line["calibration"] == payload["id"]


@pytest.mark.slow
def test_quick_start_sim_command_exits_zero(tmp_path: Path, port: int) -> None:
    out = subprocess.run(
        _sim_command(port),
        capture_output=True,
        text=True,
        timeout=180,
        env={**os.environ, "TMPDIR": str(tmp_path)},
    )
    assert out.returncode == 0, out.stderr
    assert "published cal-" in out.stdout
    assert "against the simulated ground truth" in out.stdout
