"""The Zenoh router the daemon talks to restarts: the calibration is back within 2 s."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from uscal.daemon.bench_recovery import router_restart


@pytest.mark.slow
def test_calibration_is_back_within_2_s_of_a_router_restart(tmp_path: Path) -> None:
    r = asyncio.run(router_restart(tmp_path))
    assert r["published"] and r["fetched_before"]
    assert r["same_calibration"], "after the restart a robot got another or no calibration"
    print(f"calibration back {r['recovery_s']:.2f} s after the router restart")
    assert r["recovery_s"] < 2.0, f"back after {r['recovery_s']:.2f} s"
