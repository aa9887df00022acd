"""The shipped needle model: loads, finds tips, refuses what it must; bad files stop it."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from uscal.models.needle import synth
from uscal.models.needle.infer import WEIGHTS, ModelError, NeedleModel


@pytest.fixture(scope="module")
def held_out() -> list[synth.Sample]:
    return synth.batch(9500, 40)  # a seed neither training nor calibration used


@pytest.mark.parametrize("variant", ["int8", "fp32"])
def test_shipped_model_finds_tips_on_held_out_images(variant: str, held_out) -> None:  # type: ignore[no-untyped-def]
    model = NeedleModel(variant)
    errors, false_positives = [], 0
    for s in held_out:
        result = model.find_tip(s.image, s.insertion)
        if s.tip is None:
            false_positives += result.found
            continue
        assert result.found, result.reason
        assert result.tip is not None and result.direction is not None
        errors.append(np.hypot(result.tip[0] - s.tip[0], result.tip[1] - s.tip[1]))
        assert np.dot(result.direction, s.direction) > 0.98  # insertion direction, not reverse
    assert np.median(errors) < 1.0
    assert false_positives == 0


def test_shipped_files_are_small_and_match_the_manifest() -> None:
    manifest = json.loads((WEIGHTS / "manifest.json").read_text())
    total = sum((WEIGHTS / f["file"]).stat().st_size for f in manifest["files"].values())
    assert total <= 5 * 1024 * 1024
    assert manifest["training"]["parameters"] <= 500_000


def _copy_weights(tmp_path: Path) -> Path:
    target = tmp_path / "weights"
    shutil.copytree(WEIGHTS, target)
    return target


def test_a_corrupt_model_file_is_refused_with_the_remedy(tmp_path: Path) -> None:
    weights = _copy_weights(tmp_path)
    blob = bytearray((weights / "needle_int8.onnx").read_bytes())
    blob[len(blob) // 2] ^= 0xFF
    (weights / "needle_int8.onnx").write_bytes(bytes(blob))
    with pytest.raises(ModelError, match=r"corrupt or was changed.*reinstall uscal"):
        NeedleModel("int8", weights=weights)


def test_missing_files_and_a_mismatched_model_are_refused(tmp_path: Path) -> None:
    weights = _copy_weights(tmp_path)
    manifest = json.loads((weights / "manifest.json").read_text())
    manifest["input"]["shape"] = [1, 1, 64, 64]
    (weights / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ModelError, match="does not match its manifest"):
        NeedleModel("fp32", weights=weights)
    (weights / "needle_fp32.onnx").unlink()
    with pytest.raises(ModelError, match="cannot be read"):
        NeedleModel("fp32", weights=weights)
    (weights / "manifest.json").unlink()
    with pytest.raises(ModelError, match=r"manifest .* is missing"):
        NeedleModel("int8", weights=weights)


def test_bytes_that_are_not_onnx_are_refused_even_with_a_matching_hash(tmp_path: Path) -> None:
    import hashlib

    weights = _copy_weights(tmp_path)
    junk = b"not an onnx model" * 100
    (weights / "needle_int8.onnx").write_bytes(junk)
    manifest = json.loads((weights / "manifest.json").read_text())
    manifest["files"]["int8"]["sha256"] = hashlib.sha256(junk).hexdigest()
    (weights / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ModelError, match="does not load in onnxruntime"):
        NeedleModel("int8", weights=weights)


def test_needle_cli_reports_in_the_files_own_pixels(tmp_path: Path, held_out) -> None:  # type: ignore[no-untyped-def]
    with_needle = next(s for s in held_out if s.tip is not None)
    empty = next(s for s in held_out if s.tip is None)
    big = cv2.resize(with_needle.image, (512, 400), interpolation=cv2.INTER_CUBIC)
    cv2.imwrite(str(tmp_path / "big.png"), cv2.cvtColor(big, cv2.COLOR_GRAY2BGR))  # colour
    cv2.imwrite(str(tmp_path / "empty.jpg"), empty.image)
    (tmp_path / "broken.png").write_bytes(b"\x89PNG not really")
    files = [str(tmp_path / name) for name in ("big.png", "empty.jpg", "broken.png")]
    cli = [sys.executable, "-m", "uscal.daemon.cli", "needle", "--json"]
    out = subprocess.run(
        [*cli, "--insertion", with_needle.insertion, *files],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2, out.stderr  # one file could not be read
    rows = [json.loads(line) for line in out.stdout.splitlines()]
    assert [r["found"] for r in rows] == [True, False, False]
    assert with_needle.tip is not None
    truth = (with_needle.tip[0] * 2.0 + 0.5, with_needle.tip[1] * 400 / 256 + 0.281)
    assert abs(rows[0]["tip_u"] - truth[0]) < 3 and abs(rows[0]["tip_v"] - truth[1]) < 3
    assert set(rows[0]) == {"file", "found", "tip_u", "tip_v", "direction", "confidence", "reason"}
    assert rows[1]["reason"] and "cannot read" in rows[2]["reason"]


def test_bench_needle_writes_the_table(tmp_path: Path) -> None:
    from uscal.daemon.bench import bench_needle

    text = bench_needle(tmp_path, images=20, threads=(1,))
    figures = json.loads((tmp_path / "needle.json").read_text())
    assert set(figures["sets"]) == {"synthetic_held_out", "rig_sim"}
    for rows in figures["sets"].values():
        assert set(rows) == {"fp32", "int8", "classical"}
        assert rows["int8"]["detection_rate"] > 0.5
    assert "int8_network_1_threads" in figures["latency_ms"]
    assert "written to" in text
