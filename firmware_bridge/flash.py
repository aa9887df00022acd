"""`uscal mcu flash`: copy the firmware to the rig board with mpremote.

The running firmware keeps the REPL closed (the link is binary), so the board is first asked
over the link to reboot into service mode; a board without the uscal firmware answers
mpremote's Ctrl-C directly; otherwise hold ABORT while plugging it in.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import TextIO

from uscal.firmware_bridge.firmware import messages as m
from uscal.firmware_bridge.link import McuLink

FIRMWARE_DIR = Path(__file__).parent / "firmware"
# main.py last: a board unplugged half-way keeps the old main.py, which still runs.
FIRMWARE_FILES = ("messages.py", "framing.py", "led.py", "pins.py", "app.py", "main.py")


class FlashError(RuntimeError):
    """Flashing failed; the message says what to do."""


def find_mpremote() -> str:
    tool = shutil.which(
        "mpremote", path=f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"
    )
    if tool is None:
        raise FlashError("mpremote is not installed: pip install mpremote (or .[board])")
    return tool


def flash_commands(port: str, mpremote: str) -> list[list[str]]:
    files = [str(FIRMWARE_DIR / name) for name in FIRMWARE_FILES]
    return [
        [mpremote, "connect", port, "fs", "cp", *files, ":"],
        [mpremote, "connect", port, "reset"],
    ]


async def request_service_mode(port: str, timeout: float = 3.0) -> bool:
    """Ask running uscal firmware to reboot into service mode; True when it agreed."""
    link = McuLink(port, lambda event: None)
    task = asyncio.create_task(link.run())
    try:
        return await link.wait_connected(timeout) and await link.command(m.SERVICE)
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


def _wait_for_port(port: str, timeout: float) -> bool:
    time.sleep(1.0)  # the board resets and re-enumerates on USB
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if Path(port).exists():
            return True
        time.sleep(0.2)
    return False


def flash(port: str, out: TextIO, dry_run: bool = False) -> None:
    mpremote = find_mpremote()
    commands = flash_commands(port, mpremote)
    if dry_run:
        for cmd in commands:
            print(" ".join(cmd), file=out)
        return
    if not Path(port).exists():
        raise FlashError(f"{port} does not exist: is the rig board plugged in?")
    if asyncio.run(request_service_mode(port)):
        print("the firmware rebooted into service mode", file=out)
        if not _wait_for_port(port, 15.0):
            raise FlashError(f"{port} did not come back after the reboot: replug the board")
    else:
        print("no uscal firmware answered; trying the REPL directly", file=out)
    for cmd in commands:
        try:
            done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        except subprocess.TimeoutExpired as exc:
            raise FlashError(f"{' '.join(cmd[:4])} timed out") from exc
        if done.returncode != 0:
            raise FlashError(
                f"mpremote failed ({done.stderr.strip() or done.stdout.strip()}): hold ABORT "
                "while plugging the board in (service mode), then flash again"
            )
    print(f"copied {len(FIRMWARE_FILES)} files to {port}; the board restarts", file=out)
