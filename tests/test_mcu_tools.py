"""Field-service tools for the rig board: monitor, flash, fuzz bench."""

from __future__ import annotations

import asyncio
import io
import json
import subprocess
import sys
import time
from pathlib import Path

from uscal.firmware_bridge.firmware import messages as m
from uscal.firmware_bridge.flash import FIRMWARE_DIR, FIRMWARE_FILES, request_service_mode
from uscal.firmware_bridge.fuzz import fuzz_decoder
from uscal.firmware_bridge.monitor import monitor
from uscal.firmware_bridge.protocol import Message, describe
from uscal.firmware_bridge.sim.mcu import SimMcu
from uscal.firmware_bridge.sim.physics import Sink


def test_describe_names_the_fields_and_their_values() -> None:
    assert describe(Message(m.BUTTON, 5, (m.BUTTON_CAPTURE, m.PRESS_LONG, 3))) == (
        "button seq 5 button=capture press=long counter=3"
    )
    assert describe(Message(m.BRACKET, 1, (2, m.HOLE_NONE))) == (
        "bracket seq 1 camera_hole=2 probe_hole=none"
    )
    assert describe(Message(m.ERROR, 2, (m.ERR_BAD_BODY,), "bad body")) == (
        "error seq 2 code=3 'bad body'"
    )


def test_monitor_prints_decoded_presses_from_the_board(tmp_path: Path) -> None:
    mcu = SimMcu(tmp_path / "mcu", Sink(0.2), holes=(1, 4)).start()
    out = io.StringIO()
    try:

        async def scenario() -> None:
            task = asyncio.create_task(monitor(str(tmp_path / "mcu"), out, seconds=3.0))
            await asyncio.sleep(1.0)
            mcu.press(m.BUTTON_CAPTURE, 0.05)
            mcu.hal.write(b"junk\x00")
            await task

        asyncio.run(scenario())
    finally:
        mcu.stop()
    text = out.getvalue()
    assert "link up: firmware 0.1" in text
    assert "<- bracket seq" in text and "camera_hole=1 probe_hole=4" in text
    assert "<- button seq" in text and "button=capture press=short counter=1" in text
    assert "-> ack seq" in text
    assert "heartbeat" not in text
    assert "1 bad frames" in text


def test_service_request_is_acknowledged_and_stops_the_pump(tmp_path: Path) -> None:
    sink = Sink(fill_s=60.0)
    mcu = SimMcu(tmp_path / "mcu", sink).start()
    try:
        assert asyncio.run(request_service_mode(str(tmp_path / "mcu")))
        deadline = time.monotonic() + 2
        while not (mcu.firmware and mcu.firmware.service_requested):
            assert time.monotonic() < deadline
            time.sleep(0.01)
        assert mcu.hal.pump == m.PUMP_STOP
    finally:
        mcu.stop()


def test_service_request_to_a_missing_board_says_no(tmp_path: Path) -> None:
    assert not asyncio.run(request_service_mode(str(tmp_path / "nothing"), timeout=0.5))


def test_flash_dry_run_copies_every_firmware_module_main_last() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "uscal.daemon.cli", "mcu", "flash", "--dry-run", "--port", "X"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    copy, reset = out.stdout.splitlines()
    files = copy.split(" cp ")[1].split()
    assert files[-1] == ":"
    assert [Path(f).name for f in files[:-1]] == list(FIRMWARE_FILES)
    assert sorted(FIRMWARE_FILES) == sorted(
        p.name for p in FIRMWARE_DIR.glob("*.py") if p.name != "__init__.py"
    )
    assert reset.endswith("connect X reset")


def test_flash_to_a_missing_port_says_so(tmp_path: Path) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "uscal.daemon.cli", "mcu", "flash", "--port", str(tmp_path / "x")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 4
    assert "does not exist: is the rig board plugged in?" in out.stderr


def test_fuzzed_frames_never_crash_the_decoder() -> None:
    result = fuzz_decoder(20_000, seed=7)
    assert result.crashes == 0, result.first_crash
    assert result.bad_frames > 10_000
    assert result.unchanged_passed > 0  # the stream resynchronises after the bad ones
    assert sum(result.mutation_counts.values()) == 20_000


def test_bench_fuzz_writes_its_figures(tmp_path: Path) -> None:
    cmd = [sys.executable, "-m", "uscal.daemon.cli", "bench", "fuzz", "--frames", "5000"]
    out = subprocess.run(
        [*cmd, "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    figures = json.loads((tmp_path / "fuzz.json").read_text())
    assert figures["frames"] == 5000 and figures["crashes"] == 0
    assert figures["frames_per_s"] > 0
