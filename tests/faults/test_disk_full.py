"""A full state directory: new sessions refused with a clear fault, the current calibration
still served, nothing stored lost or corrupted."""

from __future__ import annotations

import asyncio
import sqlite3
from pathlib import Path

import pytest

from uscal.daemon.bench_recovery import in_tiny_fs
from uscal.daemon.sim.rig import press
from uscal.daemon.sim.stack import running_sim
from uscal.daemon.store import Store, StoreError
from uscal.firmware_bridge.firmware import messages as m


@pytest.mark.slow
def test_a_full_tiny_filesystem_refuses_sessions_and_keeps_serving() -> None:
    r = in_tiny_fs()
    if "skipped" in r:
        pytest.skip(r["skipped"])
    assert r["first_published"]
    # No session open: the fault comes from the status loop's free-space check.
    assert r["detect_s"] is not None and r["state_full"] == "fault"
    assert "0.0 MB free" in r["fault"] and "new sessions are refused" in r["fault"]
    assert r["new_session"] == "error" and r["new_session_message"].startswith("no new session")
    assert r["served_while_full"], "a robot could not fetch the current calibration"
    assert r["recovery_s"] is not None and r["second_session"] == "ok"
    # A session open when the disk fills: nothing new is stored, nothing stored is lost.
    assert r["pairs_before_full"] == 5
    assert r["capture_full"] == "fault"
    assert "disk is full" in r["capture_full_message"]
    assert "the pair was not stored" in r["capture_full_message"]
    assert "was not stored, so it is not published" in r["finish_full_message"]
    assert r["current_after_finish"], "the current calibration changed although not stored"
    assert "stays open" in r["abort_full_message"] and r["session_open"]
    assert r["pairs_while_full"] == 5
    # Space freed: the same session goes on and publishes.
    assert r["recovery_open_s"] is not None
    assert r["second_published"] and r["new_current"]
    assert r["integrity"] == "ok"
    assert r["acknowledged"] >= 11 and r["lost_pairs"] == 0
    assert r["survived"]


def test_sqlite_full_is_a_store_error_that_says_what_to_do(tmp_path: Path) -> None:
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


def test_less_free_space_than_configured_is_a_store_fault_that_clears(tmp_path: Path) -> None:
    """Runs anywhere (no tiny filesystem): a minimum no disk here has, then one it has."""

    async def scenario() -> None:
        async with running_sim(tmp_path, store={"min_free_mb": 1e6}) as r:
            for _ in range(300):
                if "store" in r.daemon.faults and r.rig.mcu.led == m.LED_FAULT:
                    break
                await asyncio.sleep(0.01)
            fault = r.daemon.faults["store"]
            assert f"for {tmp_path} (at least 1e+06 MB needed)" in fault
            assert r.daemon.get_status()["faults"]["store"] == fault
            assert await press(r.rig, m.BUTTON_CALIBRATE) == m.LED_ERROR
            assert r.daemon.session is None
            assert r.daemon.last_message == f"no new session: {fault}"
            r.daemon.config = r.daemon.config.replace("store", min_free_mb=0.0)
            for _ in range(300):
                if "store" not in r.daemon.faults and r.rig.mcu.led == m.LED_IDLE:
                    break
                await asyncio.sleep(0.01)
            assert r.daemon.state == "idle" and not r.daemon.faults
            assert await press(r.rig, m.BUTTON_CALIBRATE) == m.LED_OK

    asyncio.run(scenario())
