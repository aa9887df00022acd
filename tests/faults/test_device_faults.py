"""Devices lost or misbehaving mid-capture on the simulated rig: refused with the reason,
nothing acknowledged is lost, and the daemon recovers on its own."""

from __future__ import annotations

import asyncio
from pathlib import Path

from uscal.daemon.bench_recovery import camera_lost, frozen_feed, mcu_unplugged


def test_camera_lost_mid_capture_is_a_fault_and_clears_when_it_returns(tmp_path: Path) -> None:
    r = asyncio.run(camera_lost(tmp_path))
    assert (r["session"], r["first_capture"]) == ("ok", "ok")
    assert r["lost_capture"] == "fault"
    assert "unplugged (2 of 5 frames)" in r["message"]  # lost in the middle of the frames
    assert r["state_while_lost"] == "fault" and "unplugged" in r["fault"]
    assert r["pairs_kept"] == 1  # the pair taken before is kept, none half-stored
    # While it is missing captures are refused at once, with the reason.
    assert r["capture_while_lost"] == "error"
    assert "cannot capture, hardware missing: camera" in r["refusal"]
    assert r["recovery_s"] is not None, "the camera fault never cleared"
    assert r["state_after"] == "collecting"
    assert (r["next_capture"], r["pairs_end"]) == ("ok", 2)


def test_mcu_unplugged_while_the_sink_drains_ends_the_capture_at_once(tmp_path: Path) -> None:
    r = asyncio.run(mcu_unplugged(tmp_path))
    assert r["draining"] and r["state_when_unplugged"] == "capturing"
    assert r["detect_s"] is not None, "the loss was never reported"
    assert "reconnect it and capture again" in r["message"]
    # Seen by the heartbeat timeout, not by the drain timeout (60 s).
    assert r["detect_s"] < r["heartbeat_timeout_s"] + 1.5
    assert r["state_while_lost"] == "fault" and r["fault"] is not None
    assert r["pairs_kept"] == 0
    assert r["recovery_s"] is not None, "no recovery after the board came back"
    assert (r["next_capture"], r["pairs_end"]) == ("ok", 1)


def test_frozen_us_feed_is_refused_without_a_fault(tmp_path: Path) -> None:
    r = asyncio.run(frozen_feed(tmp_path))
    assert (r["session"], r["first_capture"]) == ("ok", "ok")
    assert r["frozen_capture"] == "error" and "frozen" in r["message"]
    assert r["faults"] == {} and r["state_while_frozen"] == "collecting"
    assert r["pairs_kept"] == 1
    assert (r["next_capture"], r["pairs_end"]) == ("ok", 2)
