"""Config loading: every bad value stops start-up with the file, key and reason."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from uscal.daemon.config import ConfigError, load_config

EXAMPLE = Path(__file__).parent.parent / "deploy" / "uscal.example.toml"


def test_example_config_loads() -> None:
    c = load_config(EXAMPLE)
    assert c.rig.id
    assert c.session.points >= c.session.min_points
    assert Path(c.rig.geometry).is_absolute()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[session]\npoints = 2\n", "[session] points: must be >= 3, got 2"),
        ("[session]\npoints = 'ten'\n", "[session] points: expected an integer, got 'ten'"),
        ("[session]\npionts = 10\n", "[session] pionts: unknown key"),
        ("[sesion]\npoints = 10\n", "[sesion]: unknown section"),
        ("[camera]\nbackend = 'kinect'\n", "[camera] backend: must be one of realsense, oak, sim"),
        ("[marker]\nhsv_low = [1, 2]\n", "[marker] hsv_low: expected 3 items, got 2"),
        ("[marker]\nhsv_low = [1, 2, 300]\n", "[marker] hsv_low[2]: must be <= 255"),
        ("[zenoh]\nmulticast_scouting = 1\n", "[zenoh] multicast_scouting: expected true or false"),
        ("[quality]\nmax_tre_mm = nan\n", "[quality] max_tre_mm: expected a finite number"),
        ("[rig]\nid = 'a/b'\n", "[rig] id: must be non-empty without '/'"),
        ("[session]\npoints = 5\nmin_points = 6\n", "[session] min_points: must be <= points (5)"),
        ("session = 3\n", "expected a [session] table"),
        ("[session\n", "not valid TOML"),
    ],
)
def test_bad_config_is_refused_with_file_key_and_reason(
    tmp_path: Path, text: str, message: str
) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert str(path) in str(info.value)
    assert message in str(info.value)


def test_missing_file() -> None:
    with pytest.raises(ConfigError, match="cannot read config"):
        load_config("/nonexistent/uscal.toml")


def test_cli_stops_on_bad_config(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text("[quality]\nmax_tre_mm = -1\n")
    out = subprocess.run(
        [sys.executable, "-m", "uscal.daemon.cli", "run", "--config", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2
    assert (
        f"uscal: config error: {path}: [quality] max_tre_mm: must be >= 0.01, got -1.0"
        in out.stderr
    )
    assert "Traceback" not in out.stderr
