"""kill -9 of `uscal sim` in the middle of a session, then a restart on the same state."""

from __future__ import annotations

import json
import re
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from uscal.daemon.sim.stack import free_port


def _sim(state: Path, *extra: str) -> list[str]:
    port = free_port()
    cli = [sys.executable, "-m", "uscal.daemon.cli", "sim", "--points", "8"]
    return [*cli, "--listen", f"tcp/127.0.0.1:{port}", "--state-dir", str(state), *extra]


def _kill_after_pairs(state: Path, pairs: int) -> int:
    """Start the sim on `state`, SIGKILL it once it has acknowledged `pairs` pairs (no
    clean-up of any kind); returns how many it had acknowledged by then."""
    proc = subprocess.Popen(
        _sim(state), stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True
    )
    assert proc.stderr is not None
    deadline = time.monotonic() + 90
    acknowledged = 0
    while acknowledged < pairs and time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            break
        acknowledged += bool(re.search(r"captured: pair \d+/8 stored", line))
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    return acknowledged


@pytest.mark.slow
def test_every_acknowledged_pair_survives_kill_9_and_the_session_resumes(tmp_path: Path) -> None:
    acknowledged = _kill_after_pairs(tmp_path, 3)
    assert acknowledged == 3, "the sim did not get to 3 pairs"

    with sqlite3.connect(tmp_path / "uscal.db") as db:
        assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        kept = db.execute("SELECT COUNT(*) FROM pairs WHERE discarded = 0").fetchone()[0]
        open_sessions = db.execute("SELECT COUNT(*) FROM sessions WHERE ended IS NULL").fetchone()
        assert db.execute("SELECT COUNT(*) FROM calibrations").fetchone()[0] == 0
    assert kept >= acknowledged  # a pair is committed before it is acknowledged
    assert open_sessions[0] == 1

    again = subprocess.run(_sim(tmp_path, "--json"), capture_output=True, text=True, timeout=180)
    assert again.returncode == 0, again.stderr[-3000:]
    assert re.search(rf"resumed session 1 with {kept}/8 pairs", again.stderr)
    result = json.loads(again.stdout.strip().splitlines()[-1])
    assert result["pairs"] >= 6
    with sqlite3.connect(tmp_path / "uscal.db") as db:
        session_of = db.execute("SELECT session_id FROM calibrations").fetchall()
    assert session_of == [(1,)]  # the resumed session's pairs went into the calibration


@pytest.mark.slow
def test_a_handful_of_kills_at_random_moments_lose_nothing(tmp_path: Path) -> None:
    from uscal.daemon.bench import bench_faults

    line = bench_faults(tmp_path, kills=3, seed=3)
    figures = json.loads((tmp_path / "faults.json").read_text())
    assert len(figures["rounds"]) == 3
    for round_ in figures["rounds"]:
        assert round_["integrity_ok"] and round_["lost_pairs"] == 0, round_
        assert round_["bad_calibrations"] == 0 and round_["restart_published"], round_
    assert figures["survived"] == 3 and "3/3 kills survived" in line


@pytest.mark.slow
def test_a_kill_during_the_solve_leaves_no_half_done_calibration(tmp_path: Path) -> None:
    from uscal.daemon.bench_faults import check_state

    acknowledged = _kill_after_pairs(tmp_path, 8)  # the 8th pair is in: the solve starts
    assert acknowledged == 8, "the sim did not get to its 8th pair"
    state = check_state(tmp_path, acknowledged)
    assert state == {
        "integrity_ok": True, "lost_pairs": 0, "bad_calibrations": 0, "half_done": 0
    }  # fmt: skip
    with sqlite3.connect(tmp_path / "uscal.db") as db:
        stored = db.execute("SELECT COUNT(*) FROM calibrations").fetchone()[0]
        still_open = db.execute("SELECT COUNT(*) FROM sessions WHERE ended IS NULL").fetchone()[0]
    assert (stored, still_open) in ((0, 1), (1, 0))  # not solved yet, or wholly published

    again = subprocess.run(_sim(tmp_path, "--json"), capture_output=True, text=True, timeout=180)
    assert again.returncode == 0, again.stderr[-3000:]
    assert ("resumed session 1 with 8/8 pairs" in again.stderr) == (stored == 0)
    assert check_state(tmp_path, acknowledged)["half_done"] == 0
