"""The daemon on the simulated rig, in process: rejections keep it running, data is kept."""

from __future__ import annotations

import asyncio
import sqlite3
import time
from pathlib import Path

from tests.conftest import running_sim
from uscal.daemon.service import State
from uscal.daemon.sim.rig import operate
from uscal.firmware_bridge.firmware import messages as m


async def _press(rig, button: int) -> int:  # type: ignore[no-untyped-def]
    before = len(rig.mcu.hal.led_history)
    rig.mcu.press(button, 0.06)
    for _ in range(1000):
        outcome = [p for p in rig.mcu.hal.led_history[before:] if p != m.LED_BUSY]
        if outcome:
            return outcome[0]
        await asyncio.sleep(0.02)
    raise AssertionError("no LED answer")


def test_missing_marker_is_rejected_with_reason_and_the_session_goes_on(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with running_sim(tmp_path, points=6) as r:
            assert await _press(r.rig, m.BUTTON_CALIBRATE) == m.LED_OK
            r.rig.camera.visible = False
            assert await _press(r.rig, m.BUTTON_CAPTURE) == m.LED_ERROR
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
            assert await _press(r.rig, m.BUTTON_CALIBRATE) == m.LED_OK
            for i in range(3):
                r.rig.world.needle = i
                assert await _press(r.rig, m.BUTTON_CAPTURE) == m.LED_OK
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
            assert await _press(r.rig, m.BUTTON_CALIBRATE) == m.LED_OK
            r.rig.mcu.set_holes(4, 4)
            await asyncio.sleep(0.3)
            assert await _press(r.rig, m.BUTTON_CAPTURE) == m.LED_ERROR
            assert "move it back or abort" in r.daemon.last_message
            assert await _press(r.rig, m.BUTTON_ABORT) in (m.LED_IDLE,)
            assert r.daemon.session is None

    asyncio.run(scenario())


def test_camera_unplugged_is_a_fault_and_the_daemon_recovers_when_it_returns(
    tmp_path: Path,
) -> None:
    async def scenario() -> None:
        async with running_sim(tmp_path, points=6) as r:
            assert await _press(r.rig, m.BUTTON_CALIBRATE) == m.LED_OK
            r.rig.camera.connected = False
            assert await _press(r.rig, m.BUTTON_CAPTURE) == m.LED_FAULT
            assert r.daemon.state == State.FAULT
            assert "unplugged" in r.daemon.faults["camera"]
            assert r.daemon.get_status()["faults"]["camera"] == r.daemon.faults["camera"]
            # While it is missing captures are refused at once, with the reason.
            assert await _press(r.rig, m.BUTTON_CAPTURE) == m.LED_ERROR
            assert "hardware missing: camera" in r.daemon.last_message
            r.rig.camera.connected = True
            for _ in range(100):  # the status loop retries the camera every second
                if r.daemon.state != State.FAULT:
                    break
                await asyncio.sleep(0.05)
            assert r.daemon.state == State.COLLECTING and not r.daemon.faults
            assert r.daemon.session is not None and r.daemon.session.pair_ids == []
            assert await _press(r.rig, m.BUTTON_CAPTURE) == m.LED_OK

    asyncio.run(scenario())


def test_frozen_us_feed_is_refused_without_a_fault(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with running_sim(tmp_path, points=6) as r:
            assert await _press(r.rig, m.BUTTON_CALIBRATE) == m.LED_OK
            r.rig.world.needle = 0
            assert await _press(r.rig, m.BUTTON_CAPTURE) == m.LED_OK
            r.rig.ultrasound.frozen = True
            r.rig.world.needle = 1
            assert await _press(r.rig, m.BUTTON_CAPTURE) == m.LED_ERROR
            assert "frozen" in r.daemon.last_message
            assert r.daemon.state == State.COLLECTING and not r.daemon.faults
            assert r.daemon.session is not None and len(r.daemon.session.pair_ids) == 1

    asyncio.run(scenario())


def test_water_that_does_not_drain_refuses_the_camera_capture(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with running_sim(tmp_path, points=6, session={"drain_timeout_s": 0.5}) as r:
            assert await _press(r.rig, m.BUTTON_CALIBRATE) == m.LED_OK
            r.rig.sink.drain_s = 1e6  # a blocked drain hose: the level stays where it is
            r.rig.sink.set_pump(m.PUMP_FILL)
            await asyncio.sleep(0.8)
            r.rig.sink.set_pump(m.PUMP_STOP)
            assert await _press(r.rig, m.BUTTON_CAPTURE) == m.LED_ERROR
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


def test_mcu_unplugged_mid_capture_refuses_it_and_the_next_one_works(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with running_sim(tmp_path, points=6, sim={"pump_s": 3.0}) as r:
            assert await _press(r.rig, m.BUTTON_CALIBRATE) == m.LED_OK
            r.rig.sink.set_pump(m.PUMP_FILL)  # water in the sink: the capture must drain first
            await asyncio.sleep(1.0)
            r.rig.sink.set_pump(m.PUMP_STOP)
            r.rig.world.needle = 0
            r.rig.mcu.press(m.BUTTON_CAPTURE, 0.06)
            for _ in range(300):  # until the board runs the pump to drain
                if r.rig.mcu.hal.pump == m.PUMP_DRAIN:
                    break
                await asyncio.sleep(0.01)
            assert r.daemon.state == State.CAPTURING and r.rig.mcu.hal.pump == m.PUMP_DRAIN
            await asyncio.sleep(0.2)  # the drain command's ACK reaches the host: now it waits
            started = time.monotonic()
            r.rig.mcu.unplug()  # the USB cable comes out while the sink drains
            for _ in range(400):
                if "rig board was lost while the sink should drain" in r.daemon.last_message:
                    break
                await asyncio.sleep(0.01)
            assert "reconnect it and capture again" in r.daemon.last_message
            assert time.monotonic() - started < r.config.mcu.heartbeat_timeout_s + 1.5
            assert r.daemon.state == State.FAULT and "mcu" in r.daemon.faults
            assert r.daemon.session is not None and r.daemon.session.pair_ids == []
            r.rig.mcu.plug()
            assert await r.daemon.link.wait_connected(5.0)
            await asyncio.sleep(0.3)
            assert r.daemon.state == State.COLLECTING and not r.daemon.faults
            assert await _press(r.rig, m.BUTTON_CAPTURE) == m.LED_OK

    asyncio.run(scenario())


def test_a_full_disk_is_a_store_error_that_says_so(tmp_path: Path) -> None:
    from uscal.daemon.store import Store, StoreError

    store = Store(tmp_path / "uscal.db")
    sid = store.open_session(1, 2, 10)
    pages = store._db.execute("PRAGMA page_count").fetchone()[0]
    store._db.execute(f"PRAGMA max_page_count = {pages}")  # SQLITE_FULL, as on a full disk
    try:
        for _ in range(50):
            store.add_pair(sid, (1.0, 2.0), (3.0, 4.0, 5.0), {"pad": "x" * 3000})
    except StoreError as exc:
        assert "disk is full: free space there; nothing stored is lost" in str(exc)
    else:
        raise AssertionError("the page limit never filled the database")
    finally:
        store.close()
    with sqlite3.connect(tmp_path / "uscal.db") as db:
        assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
