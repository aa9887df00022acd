"""The firmware is valid MicroPython: every file compiles with mpy-cross."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

FIRMWARE = Path(__file__).parent.parent / "firmware_bridge" / "firmware"


@pytest.mark.parametrize("source", sorted(FIRMWARE.glob("*.py")), ids=lambda p: p.name)
def test_compiles_with_mpy_cross(source: Path, tmp_path: Path) -> None:
    tool = shutil.which(
        "mpy-cross", path=f"{Path(sys.executable).parent}:{os.environ.get('PATH', '')}"
    )
    assert tool is not None, "mpy-cross is a dev dependency: pip install -e .[dev]"
    out = subprocess.run(
        [tool, "-o", str(tmp_path / "out.mpy"), str(source)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "out.mpy").stat().st_size > 0
