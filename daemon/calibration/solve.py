"""The solve: validate the pairs, fit each model, choose, and measure the result.

Quality figures follow the seed's definitions: CR = mean |T p_image - p_camera| and
TRE = sqrt(mean |T p_image - p_camera|^2), in sample and leave-one-out. Outliers are points
whose leave-one-out residual lies far above the robust spread (median + 3.5 x 1.4826 MAD,
with a floor so noise-free data flags nothing).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uscal.daemon.calibration import models
from uscal.daemon.calibration.decompose import ImagePlane, image_plane
from uscal.daemon.calibration.errors import SolveInputError

Array = NDArray[np.float64]
MODELS = ("affine", "similarity", "anisotropic")
COLLINEAR_SPREAD = 1e-3  # minor/major singular value of the centred image points
OUTLIER_Z = 3.5
OUTLIER_FLOOR_MM = 0.25


@dataclass(frozen=True)
class Calibration:
    """A solved calibration and everything that says how good it is."""

    model: str
    model_reason: str
    T_probe_from_image: Array
    T_camera_from_probe: Array
    residuals_mm: Array
    loo_residuals_mm: Array | None
    outliers: list[int]
    condition: float
    min_singular_value: float
    spread: float
    plane: ImagePlane
    candidates_loo_tre_mm: dict[str, float]
    uncertainty95_mm: dict[str, float] = field(default_factory=dict)

    @property
    def T_camera_from_image(self) -> Array:
        return self.T_camera_from_probe @ self.T_probe_from_image

    @property
    def n(self) -> int:
        return len(self.residuals_mm)

    @property
    def cr_mm(self) -> float:
        return float(self.residuals_mm.mean())

    @property
    def tre_mm(self) -> float:
        return float(np.sqrt((self.residuals_mm**2).mean()))

    @property
    def loo_cr_mm(self) -> float | None:
        r = self.loo_residuals_mm
        return None if r is None else float(r.mean())

    @property
    def loo_tre_mm(self) -> float | None:
        r = self.loo_residuals_mm
        return None if r is None else float(np.sqrt((r**2).mean()))

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready figures (mm, px, degrees)."""
        loo = self.loo_residuals_mm
        return {
            "model": self.model,
            "model_reason": self.model_reason,
            "n_pairs": self.n,
            "T_probe_from_image": self.T_probe_from_image.tolist(),
            "T_camera_from_probe": self.T_camera_from_probe.tolist(),
            "T_camera_from_image": self.T_camera_from_image.tolist(),
            "cr_mm": self.cr_mm,
            "tre_mm": self.tre_mm,
            "loo_cr_mm": self.loo_cr_mm,
            "loo_tre_mm": self.loo_tre_mm,
            "residuals_mm": self.residuals_mm.tolist(),
            "loo_residuals_mm": None if loo is None else loo.tolist(),
            "outliers": list(self.outliers),
            "mm_per_px": list(self.plane.mm_per_px),
            "axis_angle_deg": self.plane.axis_angle_deg,
            "skew_deg": self.plane.skew_deg,
            "plane_normal_probe": list(self.plane.normal_probe),
            "tf_probe_from_image_plane": self.plane.tf(),
            "condition": self.condition,
            "min_singular_value": self.min_singular_value,
            "spread": self.spread,
            "candidates_loo_tre_mm": dict(self.candidates_loo_tre_mm),
            "uncertainty95_mm": dict(self.uncertainty95_mm),
        }


def _as_points(name: str, values: Any, width: int) -> Array:
    try:
        arr = np.asarray(values, dtype=float)
    except (TypeError, ValueError) as exc:
        raise SolveInputError(f"{name}: not numeric ({exc})") from exc
    if arr.ndim != 2 or arr.shape[1] != width:
        raise SolveInputError(f"{name} has shape {arr.shape}, expected (N, {width})")
    bad = np.flatnonzero(~np.isfinite(arr).all(axis=1))
    if bad.size:
        raise SolveInputError(f"{name} row {int(bad[0])} is not finite: {arr[bad[0]].tolist()}")
    return arr


def check_rigid(T: Any, name: str = "T_camera_from_probe") -> Array:
    """A 4x4 rigid transform, or a SolveInputError saying what is wrong with it."""
    arr = np.asarray(T, dtype=float)
    if arr.shape != (4, 4):
        raise SolveInputError(f"{name} has shape {arr.shape}, expected (4, 4)")
    if not np.isfinite(arr).all():
        raise SolveInputError(f"{name} is not finite")
    if not np.allclose(arr[3], [0, 0, 0, 1], atol=1e-9):
        raise SolveInputError(f"{name}: last row must be [0, 0, 0, 1], got {arr[3].tolist()}")
    R = arr[:3, :3]
    if abs(np.linalg.det(R)) < 1e-9:
        raise SolveInputError(f"{name} is singular (det {np.linalg.det(R):.3g})")
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise SolveInputError(f"{name} is not a rigid transform (its 3x3 is not a rotation)")
    return arr


def image_spread(p_image: Array) -> tuple[float, float]:
    """(minor/major spread of the centred points, smallest singular value of the design)."""
    centred = p_image - p_image.mean(axis=0)
    s = np.linalg.svd(centred, compute_uv=False)
    spread = float(s[1] / s[0]) if s[0] > 0 else 0.0
    design_sv = np.linalg.svd(models.homogeneous(p_image), compute_uv=False)
    return spread, float(design_sv[-1])


def _check_pairs(p_image: Array, p_camera: Array, min_separation_px: float) -> None:
    if len(p_image) != len(p_camera):
        raise SolveInputError(
            f"p_image has {len(p_image)} rows but p_camera has {len(p_camera)}: pairs must match"
        )
    if len(p_image) < 3:
        raise SolveInputError(f"need at least 3 pairs, got {len(p_image)}")
    d = np.linalg.norm(p_image[:, None, :] - p_image[None, :, :], axis=2)
    d[np.tril_indices(len(p_image))] = np.inf
    i, j = np.unravel_index(int(np.argmin(d)), d.shape)
    if d[i, j] < min_separation_px:
        raise SolveInputError(
            f"rows {i} and {j} are duplicates: image points {d[i, j]:.3g} px apart "
            f"(< {min_separation_px} px); retake one of them at another needle position"
        )
    spread, _ = image_spread(p_image)
    if spread < COLLINEAR_SPREAD:
        raise SolveInputError(
            f"the image points are collinear (spread {spread:.2g} < {COLLINEAR_SPREAD}): "
            "add needle positions off that line"
        )


def _condition(p_image: Array) -> float:
    design = models.homogeneous(p_image) @ models._normaliser(p_image).T
    return float(np.linalg.cond(design))


def outliers_from(loo: Array | None) -> list[int]:
    if loo is None:
        return []
    finite = loo[np.isfinite(loo)]
    median = float(np.median(finite))
    spread = max(1.4826 * float(np.median(np.abs(finite - median))), OUTLIER_FLOOR_MM)
    return [int(i) for i in np.flatnonzero(~np.isfinite(loo) | (loo > median + OUTLIER_Z * spread))]


def _rms(x: Array) -> float:
    return float(np.sqrt((x**2).mean()))


def choose_model(p_image: Array, p_probe: Array) -> tuple[str, str, dict[str, float]]:
    """The model with the smallest leave-one-out TRE, and why."""
    scores = {m: _rms(models.loo_residuals(m, p_image, p_probe)) for m in MODELS}
    best = min(MODELS, key=lambda m: (scores[m], models.N_PARAMETERS[m]))
    others = ", ".join(f"{m} {scores[m]:.3f}" for m in MODELS if m != best)
    return best, f"lowest leave-one-out TRE: {best} {scores[best]:.3f} mm (vs {others} mm)", scores


def bootstrap_uncertainty(
    model: str,
    p_image: Array,
    p_probe: Array,
    T: Array,
    eval_px: dict[str, Array],
    rounds: int,
    seed: int,
) -> dict[str, float]:
    """95th percentile of the mapped-point change over bootstrap refits, per named point."""
    rng = np.random.default_rng(seed)
    names = list(eval_px)
    pts = np.array([eval_px[k] for k in names], dtype=float)
    ref = models.apply(T, pts)
    errors = []
    for _ in range(rounds):
        idx = rng.integers(0, len(p_image), len(p_image))
        sample = p_image[idx]
        if len(np.unique(idx)) < 3 or image_spread(np.unique(sample, axis=0))[0] < COLLINEAR_SPREAD:
            continue
        Tb = models.FITS[model](sample, p_probe[idx])
        errors.append(np.linalg.norm(models.apply(Tb, pts) - ref, axis=1))
    if not errors:
        return {}
    p95 = np.percentile(np.array(errors), 95, axis=0)
    return {name: float(v) for name, v in zip(names, p95, strict=True)}


def eval_points(
    p_image: Array, extent: tuple[float, float, float, float] | None
) -> dict[str, Array]:
    """Image corners and centre (of `extent` = u0, u1, v0, v1, else the points' bounds)."""
    if extent is None:
        (u0, v0), (u1, v1) = p_image.min(axis=0), p_image.max(axis=0)
    else:
        u0, u1, v0, v1 = extent
    return {
        "top_left": np.array([u0, v0]),
        "top_right": np.array([u1, v0]),
        "bottom_left": np.array([u0, v1]),
        "bottom_right": np.array([u1, v1]),
        "centre": np.array([(u0 + u1) / 2, (v0 + v1) / 2]),
    }


def solve(
    p_image: Any,
    p_camera: Any,
    T_camera_from_probe: Any,
    model: str = "auto",
    *,
    bootstrap: int = 200,
    seed: int = 0,
    min_separation_px: float = 1.0,
    extent: tuple[float, float, float, float] | None = None,
) -> Calibration:
    """Solve T_probe_from_image from pairs; raises SolveInputError on input it refuses."""
    if model not in (*MODELS, "auto"):
        raise SolveInputError(f"unknown model {model!r}: use one of {', '.join(MODELS)} or auto")
    img = _as_points("p_image", p_image, 2)
    cam = _as_points("p_camera", p_camera, 3)
    T_cp = check_rigid(T_camera_from_probe)
    _check_pairs(img, cam, min_separation_px)
    p_probe = models.apply_rigid(np.asarray(np.linalg.inv(T_cp), np.float64), cam)
    if model == "auto":
        chosen, reason, scores = choose_model(img, p_probe)
    else:
        chosen, reason = model, "chosen by the caller"
        scores = {}
    T = models.FITS[chosen](img, p_probe)
    residuals = np.linalg.norm(models.apply(T, img) - p_probe, axis=1)
    loo = models.loo_residuals(chosen, img, p_probe) if len(img) > 3 else None
    if loo is not None and chosen not in scores:
        scores[chosen] = _rms(loo)
    spread, min_sv = image_spread(img)
    uncertainty = (
        bootstrap_uncertainty(chosen, img, p_probe, T, eval_points(img, extent), bootstrap, seed)
        if bootstrap > 0 and len(img) > 3
        else {}
    )
    return Calibration(
        model=chosen,
        model_reason=reason,
        T_probe_from_image=T,
        T_camera_from_probe=T_cp,
        residuals_mm=residuals,
        loo_residuals_mm=loo,
        outliers=outliers_from(loo),
        condition=_condition(img),
        min_singular_value=min_sv,
        spread=spread,
        plane=image_plane(T),
        candidates_loo_tre_mm=scores,
        uncertainty95_mm=uncertainty,
    )
