"""The calibration solver: exact recovery, invariance, honest figures, refusals."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.strategies import image_points, rigid, transforms
from uscal.daemon.calibration import SolveInputError, solve
from uscal.daemon.calibration.decompose import quaternion_xyzw, rotation_from_quaternion
from uscal.daemon.calibration.models import apply, apply_rigid
from uscal.daemon.sim.world import SEED_T_PROBE_FROM_IMAGE

T_CP = np.eye(4)
T_CP[:3, 3] = [35.31, -50.24, 349.0]


@pytest.mark.parametrize("model", ["affine", "similarity", "anisotropic"])
@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_noise_free_data_is_recovered(model: str, data: st.DataObject) -> None:
    T = data.draw(transforms(model))
    T_cp = data.draw(rigid())
    img = data.draw(image_points())
    cam = apply(T_cp @ T, img)
    cal = solve(img, cam, T_cp, model, bootstrap=0)
    scale = 1.0 + np.abs(T).max()
    assert np.abs(cal.T_probe_from_image - T).max() <= 1e-9 * scale
    assert cal.tre_mm <= 1e-8 * (1 + np.abs(cam).max())


@settings(max_examples=25, deadline=None)
@given(data=st.data())
def test_rigid_motion_of_camera_frame_changes_nothing(data: st.DataObject) -> None:
    T = data.draw(transforms("anisotropic"))
    img = data.draw(image_points(min_n=6))
    rng = np.random.default_rng(data.draw(st.integers(0, 1000)))
    cam = apply(T_CP @ T, img) + rng.normal(0, 0.5, (len(img), 3))
    motion = data.draw(rigid())
    a = solve(img, cam, T_CP, "auto", bootstrap=0)
    b = solve(img, apply_rigid(motion, cam), motion @ T_CP, "auto", bootstrap=0)
    assert a.model == b.model
    assert np.allclose(a.T_probe_from_image, b.T_probe_from_image, atol=1e-7)
    assert np.allclose(a.residuals_mm, b.residuals_mm, atol=1e-7)
    assert a.loo_tre_mm == pytest.approx(b.loo_tre_mm, abs=1e-7)


@pytest.mark.parametrize("model", ["affine", "similarity", "anisotropic"])
@settings(max_examples=25, deadline=None)
@given(data=st.data())
def test_leave_one_out_is_never_better_than_in_sample(model: str, data: st.DataObject) -> None:
    T = data.draw(transforms(model))
    img = data.draw(image_points(min_n=5))
    rng = np.random.default_rng(data.draw(st.integers(0, 1000)))
    cam = apply(T_CP @ T, img) + rng.normal(0, 0.7, (len(img), 3))
    cal = solve(img, cam, T_CP, model, bootstrap=0)
    assert cal.loo_tre_mm is not None and cal.loo_cr_mm is not None
    assert cal.loo_tre_mm >= cal.tre_mm - 1e-12


def test_affine_loo_closed_form_matches_refits() -> None:
    rng = np.random.default_rng(4)
    img = np.column_stack([rng.uniform(-100, 100, 12), rng.uniform(0, 240, 12)])
    cam = apply(T_CP @ SEED_T_PROBE_FROM_IMAGE, img) + rng.normal(0, 0.5, (12, 3))
    cal = solve(img, cam, T_CP, "affine", bootstrap=0)
    for i in range(12):
        keep = np.arange(12) != i
        sub = solve(img[keep], cam[keep], T_CP, "affine", bootstrap=0)
        err = np.linalg.norm(apply(sub.T_camera_from_image, img[i : i + 1])[0] - cam[i])
        assert cal.loo_residuals_mm is not None
        assert cal.loo_residuals_mm[i] == pytest.approx(err, rel=1e-9)


def _noisy_sim(seed: int, n: int = 12) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    img_true = np.column_stack([rng.uniform(-110, 110, n), rng.uniform(20, 230, n)])
    cam = apply(T_CP @ SEED_T_PROBE_FROM_IMAGE, img_true) + rng.normal(
        0, 0.5 / np.sqrt(3), (n, 3)
    ) * np.sqrt(3)
    img = img_true + rng.normal(0, 0.75, img_true.shape)
    return img, cam, img_true


def test_auto_beats_or_ties_affine_on_realistic_noise() -> None:
    for seed in range(20):
        img, cam, _ = _noisy_sim(seed)
        auto = solve(img, cam, T_CP, "auto", bootstrap=0)
        affine = solve(img, cam, T_CP, "affine", bootstrap=0)
        assert auto.loo_tre_mm is not None and affine.loo_tre_mm is not None
        assert auto.loo_tre_mm <= affine.loo_tre_mm + 1e-12
        assert auto.model_reason.startswith("lowest leave-one-out TRE")


def test_gross_outlier_is_flagged() -> None:
    for seed in range(10):
        img, cam, _ = _noisy_sim(seed)
        cam[5] += [0.0, 8.0, 0.0]
        cal = solve(img, cam, T_CP, "auto", bootstrap=0)
        assert 5 in cal.outliers
        assert len(cal.outliers) <= 2


def test_clean_data_flags_no_outlier() -> None:
    img, cam, _ = _noisy_sim(3)
    assert solve(img, cam, T_CP, "auto", bootstrap=0).outliers == []


def test_seed_transform_physics_and_tf() -> None:
    img = np.array([[-100.0, 10], [100, 20], [0, 200], [50, 120], [-60, 150]])
    cal = solve(img, apply(T_CP @ SEED_T_PROBE_FROM_IMAGE, img), T_CP, "affine", bootstrap=0)
    su, sv = cal.plane.mm_per_px
    assert su == pytest.approx(np.hypot(0.3418, 0.0025), rel=1e-9)
    assert sv == pytest.approx(np.hypot(0.0074, 0.3502), rel=1e-9)
    tf = cal.plane.tf()
    R = rotation_from_quaternion(np.array(tf["quaternion_xyzw"]))
    assert np.allclose(R @ R.T, np.eye(3))
    assert np.allclose(np.array(tf["translation_m"]) * 1000, SEED_T_PROBE_FROM_IMAGE[:3, 2])


@given(st.lists(st.floats(-1, 1), min_size=4, max_size=4))
def test_quaternion_round_trip(q: list[float]) -> None:
    qa = np.array(q)
    if np.linalg.norm(qa) < 1e-3:
        return
    R = rotation_from_quaternion(qa)
    assert np.allclose(rotation_from_quaternion(np.array(quaternion_xyzw(R))), R, atol=1e-9)


def test_bootstrap_reports_corners_and_centre() -> None:
    img, cam, _ = _noisy_sim(1)
    cal = solve(img, cam, T_CP, "similarity", bootstrap=100, seed=3)
    assert set(cal.uncertainty95_mm) == {
        "top_left",
        "top_right",
        "bottom_left",
        "bottom_right",
        "centre",
    }
    assert cal.uncertainty95_mm["centre"] < max(cal.uncertainty95_mm.values())
    again = solve(img, cam, T_CP, "similarity", bootstrap=100, seed=3)
    assert again.uncertainty95_mm == cal.uncertainty95_mm


@pytest.mark.parametrize(
    ("img", "cam", "T", "message"),
    [
        ([[0, 0], [10, 0]], [[0, 0, 0], [1, 0, 0]], T_CP, "at least 3 pairs"),
        ([[0, 0], [10, 0], [20, 0], [30, 0]], np.zeros((4, 3)), T_CP, "collinear"),
        (
            [[0, 0], [10, 0], [0, 10], [0.2, 0]],
            np.zeros((4, 3)),
            T_CP,
            "rows 0 and 3 are duplicates",
        ),
        (
            [[0, 0], [10, 0], [0, float("nan")]],
            np.zeros((3, 3)),
            T_CP,
            "p_image row 2 is not finite",
        ),
        ([[0, 0], [10, 0], [0, 10]], np.zeros((3, 2)), T_CP, "expected (N, 3)"),
        ([[0, 0], [10, 0], [0, 10]], np.zeros((4, 3)), T_CP, "pairs must match"),
        ([[0, 0], [10, 0], [0, 10]], np.zeros((3, 3)), np.zeros((4, 4)), "last row"),
        ([[0, 0], [10, 0], [0, 10]], np.zeros((3, 3)), np.diag([1.0, 1, 0, 1]), "singular"),
        ([[0, 0], [10, 0], [0, 10]], np.zeros((3, 3)), np.diag([2.0, 1, 1, 1]), "not a rigid"),
    ],
)
def test_refusals_name_the_reason(img: object, cam: object, T: object, message: str) -> None:
    with pytest.raises(SolveInputError, match=message.replace("(", r"\(").replace(")", r"\)")):
        solve(img, cam, T, bootstrap=0)


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "uscal.daemon.cli", *args],
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_cli_solve_json(tmp_path) -> None:
    img, cam, _ = _noisy_sim(2)
    csv = tmp_path / "pairs.csv"
    csv.write_text(
        "u,v,x,y,z\n"
        + "\n".join(",".join(f"{v:.6f}" for v in (*a, *b)) for a, b in zip(img, cam, strict=True))
    )
    out = _cli("solve", str(csv), "--camera-from-probe", "35.31,-50.24,349.0", "--json")
    assert out.returncode == 0, out.stderr
    d = json.loads(out.stdout)
    for key in (
        "model",
        "T_probe_from_image",
        "T_camera_from_image",
        "cr_mm",
        "tre_mm",
        "loo_cr_mm",
        "loo_tre_mm",
        "residuals_mm",
        "outliers",
        "mm_per_px",
        "condition",
    ):
        assert key in d
    assert len(d["residuals_mm"]) == len(img)
    assert np.array(d["T_probe_from_image"]).shape == (4, 3)
    direct = solve(img, cam, T_CP, "auto", bootstrap=0)
    assert d["model"] == direct.model
    assert np.allclose(d["T_probe_from_image"], direct.T_probe_from_image, atol=1e-5)
    text = _cli("solve", str(csv), "--camera-from-probe", "35.31,-50.24,349.0")
    assert text.returncode == 0 and "leave-one-out" in text.stdout


@pytest.mark.parametrize(
    ("content", "translation", "message"),
    [
        ("u,v,x,y,z\n1,2,3,4,5\n1,x,3,4,5\n", "0,0,0", "line 3: v = 'x' is not a number"),
        ("u,v,x,y\n1,2,3,4\n", "0,0,0", "header must be u,v,x,y,z"),
        ("u,v,x,y,z\n1,2,3,4\n", "0,0,0", "line 2: expected 5 values"),
        ("u,v,x,y,z\n1,2,3,4,inf\n", "0,0,0", "line 2: z = inf is not finite"),
        ("u,v,x,y,z\n0,0,0,0,0\n1,0,0,0,0\n", "0,0,0", "at least 3 pairs"),
        ("u,v,x,y,z\n0,0,0,0,0\n10,0,0,0,0\n0,10,0,0,0\n", "1,2", "three finite numbers"),
    ],
)
def test_cli_solve_bad_input_one_line(
    tmp_path, content: str, translation: str, message: str
) -> None:
    csv = tmp_path / "pairs.csv"
    csv.write_text(content)
    out = _cli("solve", str(csv), "--camera-from-probe", translation)
    assert out.returncode == 2
    assert message in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1
