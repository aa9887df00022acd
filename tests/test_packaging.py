"""The wheel maps the top-level folders into one `uscal` namespace, and installs cleanly."""

from __future__ import annotations

import subprocess
import sys
import venv
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).parent.parent


@pytest.mark.slow
def test_wheel_installs_into_a_clean_venv_and_imports(tmp_path: Path) -> None:
    build = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-w",
            str(tmp_path / "dist"),
            str(ROOT),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert build.returncode == 0, build.stderr
    (wheel,) = (tmp_path / "dist").glob("uscal-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    top = {n.split("/")[0] for n in names if not n.startswith("uscal-")}
    assert top == {"uscal"}, top
    assert "uscal/daemon/schemas/calibration.schema.json" in names
    assert "uscal/firmware_bridge/firmware/main.py" in names

    env = tmp_path / "venv"
    venv.create(env, with_pip=True)
    py = env / "bin" / "python"
    install = subprocess.run(
        [str(py), "-m", "pip", "install", "-q", "--no-deps", str(wheel)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert install.returncode == 0, install.stderr
    # Modules without third-party imports load in the clean venv; the rest need the deps.
    probe = subprocess.run(
        [
            str(py),
            "-c",
            "import uscal.daemon, uscal.daemon.config, uscal.firmware_bridge.firmware.framing as f;"
            "print(uscal.daemon.__version__, hex(f.crc16(b'123456789')))",
        ],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
    )
    assert probe.returncode == 0, probe.stderr
    assert probe.stdout.split() == ["0.1.0", "0xd64e"]
    missing = subprocess.run(
        [str(py), "-c", "import daemon"], capture_output=True, text=True, cwd=tmp_path
    )
    assert missing.returncode != 0
