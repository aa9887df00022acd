"""deploy/install.sh into a throwaway root, twice: idempotent, and it keeps local config."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from uscal.daemon.config import load_config

REPO = Path(__file__).parent.parent


@pytest.mark.slow
def test_install_twice_into_a_throwaway_root(tmp_path: Path) -> None:
    wheels = tmp_path / "wheels"
    pip_wheel = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation"]
    build = subprocess.run(
        [*pip_wheel, "-q", "-w", str(wheels), str(REPO)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert build.returncode == 0, build.stderr
    (wheel,) = wheels.glob("uscal-*.whl")
    root = tmp_path / "root"
    cmd = [
        "sh",
        str(REPO / "deploy" / "install.sh"),
        "--root",
        str(root),
        "--no-apt",
        "--no-systemctl",
        "--source",
        str(wheel),
        "--pip-args",
        "--no-index --no-deps",
    ]
    first = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert first.returncode == 0, first.stdout + first.stderr
    config = root / "etc/uscal/uscal.toml"
    assert "wrote" in first.stdout and config.exists()
    assert load_config(config).rig.id == "rig-01"  # the installed config is valid
    config.write_text(config.read_text().replace('id = "rig-01"', 'id = "rig-07"'))

    second = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert second.returncode == 0, second.stdout + second.stderr
    assert f"keeping {config}" in second.stdout
    assert load_config(config).rig.id == "rig-07"  # local edits survive an update
    assert (root / "etc/systemd/system/uscal.service").read_text() == (
        REPO / "deploy/uscal.service"
    ).read_text()
    assert (root / "etc/udev/rules.d/99-uscal.rules").exists()
    assert (root / "var/lib/uscal").is_dir()
    site = list((root / "opt/uscal/venv/lib").glob("python3*/site-packages/uscal/daemon"))
    assert site, "uscal is not in the installed venv"


def test_install_refuses_an_unknown_option() -> None:
    out = subprocess.run(
        ["sh", str(REPO / "deploy" / "install.sh"), "--frobnicate"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 2 and "unknown option --frobnicate" in out.stderr
