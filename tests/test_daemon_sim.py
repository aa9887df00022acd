"""The daemon on the simulated rig, in process: rejections keep it running, data is kept."""

from __future__ import annotations

import asyncio
import platform
import sqlite3
from pathlib import Path

import numpy as np

from uscal.daemon.service import WORKER_THREADS, State
from uscal.daemon.sim.rig import operate, press
from uscal.daemon.sim.stack import running_sim
from uscal.firmware_bridge.firmware import messages as m


def test_missing_marker_is_rejected_with_reason_and_the_session_goes_on(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with running_sim(tmp_path, points=6) as r:
            assert await press(r.rig, m.BUTTON_CALIBRATE) == m.LED_OK
            r.rig.camera.visible = False
            assert await press(r.rig, m.BUTTON_CAPTURE) == m.LED_ERROR
            assert "no marker found in the colour image" in r.daemon.last_message
            assert r.daemon.state == State.COLLECTING
            assert r.daemon.session is not None and r.daemon.session.pair_ids == []
            r.rig.camera.visible = True
            assert await operate(r.rig, 6)
            assert r.daemon.last_calibration is not None

    asyncio.run(scenario())


def test_mcu_garbage_mid_session_is_survived(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with running_sim(tmp_path, points=6) as r:
            for junk in (b"\xde\xad\xbe\xef" * 50, b"\x00\x00\x01\x02\x00", bytes(range(256))):
                r.rig.mcu.hal.write(junk + b"\x00")
            assert await operate(r.rig, 6)
            status = r.daemon.link.get_status()
            assert status["bad_frames"] >= 2
            assert status["connected"]
            assert r.daemon.last_calibration is not None

    asyncio.run(scenario())


def test_acknowledged_pairs_are_on_disk_and_a_restart_resumes(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with running_sim(tmp_path, points=8) as r:
            assert await press(r.rig, m.BUTTON_CALIBRATE) == m.LED_OK
            for i in range(3):
                r.rig.world.needle = i
                assert await press(r.rig, m.BUTTON_CAPTURE) == m.LED_OK
            db = r.config.store.path
            # Another connection sees every acknowledged pair: committed, not buffered.
            with sqlite3.connect(db) as other:
                assert other.execute("SELECT COUNT(*) FROM pairs").fetchone()[0] == 3
        async with running_sim(tmp_path, points=8) as r2:
            assert r2.daemon.state == State.COLLECTING
            assert r2.daemon.session is not None and len(r2.daemon.session.pair_ids) == 3

    asyncio.run(scenario())


def test_bracket_moved_mid_session_refuses_captures(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with running_sim(tmp_path, points=6) as r:
            assert await press(r.rig, m.BUTTON_CALIBRATE) == m.LED_OK
            r.rig.mcu.set_holes(4, 4)
            await asyncio.sleep(0.3)
            assert await press(r.rig, m.BUTTON_CAPTURE) == m.LED_ERROR
            assert "move it back or abort" in r.daemon.last_message
            assert await press(r.rig, m.BUTTON_ABORT) in (m.LED_IDLE,)
            assert r.daemon.session is None

    asyncio.run(scenario())


def test_water_that_does_not_drain_refuses_the_camera_capture(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with running_sim(tmp_path, points=6, session={"drain_timeout_s": 0.5}) as r:
            assert await press(r.rig, m.BUTTON_CALIBRATE) == m.LED_OK
            r.rig.sink.drain_s = 1e6  # a blocked drain hose: the level stays where it is
            r.rig.sink.set_pump(m.PUMP_FILL)
            await asyncio.sleep(0.8)
            r.rig.sink.set_pump(m.PUMP_STOP)
            assert await press(r.rig, m.BUTTON_CAPTURE) == m.LED_ERROR
            assert "did not drain within" in r.daemon.last_message
            assert r.rig.camera.frames_rendered == 0  # no camera capture through water
            assert r.daemon.session is not None and r.daemon.session.pair_ids == []

    asyncio.run(scenario())


def test_soak_of_three_calibrations_reports_resources() -> None:
    from uscal.daemon.bench_soak import soak

    result = soak(3, points=6)
    assert result["published"] == 3
    assert result["fd_growth"] <= 2  # no descriptor leaked per calibration
    assert len(result["rss_mb_series"]) == 4
    assert max(result["threads_series"]) <= result["start"]["threads"] + WORKER_THREADS
    if platform.libc_ver()[0] == "glibc":  # the daemon tuned malloc (see daemon/memory.py)
        assert result["malloc"] == {"M_MMAP_THRESHOLD": 1 << 20, "M_ARENA_MAX": 2}


def test_an_outlier_refuses_the_solve_names_its_pair_and_a_retake_publishes(
    tmp_path: Path,
) -> None:
    """A marker that slipped 3 mm for one capture: the solve is refused, that pair is dropped
    and named, and the operator's next good capture publishes without it."""

    async def scenario() -> None:
        refusals: list[dict] = []  # type: ignore[type-arg]
        captured: list[int] = []
        async with running_sim(tmp_path, points=8, quality={"bootstrap": 20}) as r:
            r.daemon.listeners.append(lambda ev: refusals.append(ev) if "retake" in ev else None)
            r.daemon.listeners.append(
                lambda ev: captured.append(ev["pair_id"]) if ev["kind"] == "captured" else None
            )
            assert await press(r.rig, m.BUTTON_CALIBRATE) == m.LED_OK
            for needle in range(7):
                r.rig.world.needle = needle
                assert await press(r.rig, m.BUTTON_CAPTURE) == m.LED_OK
            r.rig.world.needle = 7
            r.rig.camera.marker_offset_mm = np.array([3.0, 0.0, 0.0])
            before = len(r.rig.mcu.hal.led_history)
            assert await press(r.rig, m.BUTTON_CAPTURE) == m.LED_OK  # stored, then the solve
            for _ in range(1000):
                if m.LED_ERROR in r.rig.mcu.hal.led_history[before:]:
                    break
                await asyncio.sleep(0.02)
            assert m.LED_BUSY in r.rig.mcu.hal.led_history[before + 2 :]  # the solve showed
            (refusal,) = refusals
            (bad,) = refusal["retake"]
            assert bad == captured[7]  # the pair taken with the slipped marker
            kept = r.store.pairs(r.daemon.session.id)  # type: ignore[union-attr]
            assert len(kept) == 7 and bad not in {p.id for p in kept}
            assert f"pairs {bad} are outliers" in refusal["message"]
            assert r.daemon.state == State.COLLECTING and r.daemon.last_calibration is None
            r.rig.camera.marker_offset_mm = np.zeros(3)
            assert await operate(r.rig, 8, resumed_pairs=7)  # the operator goes on capturing
            published = r.daemon.last_calibration
            assert published is not None and bad not in published["pair_ids"]
            assert len(published["pair_ids"]) == 8

    asyncio.run(scenario())
