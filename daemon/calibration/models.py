"""Least-squares fits of the image plane into the probe frame, one per model.

Each fit takes `p_image` (N x 2, px) and `p_probe` (N x 3, mm) and returns
`T_probe_from_image`, the 4x3 matrix that maps [u, v, 1] to [x, y, z, 1]:

- ``affine``: the seed's general 4x3 (9 parameters), by an SVD least-squares solve;
- ``similarity``: rotation, one mm/px scale and translation (7), by Umeyama's closed form;
- ``anisotropic``: rotation, separate u and v scales and translation (8), by alternating
  exact sub-problems (orthogonal Procrustes, then two 1-D regressions) from the affine start.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

N_PARAMETERS = {"affine": 9, "similarity": 7, "anisotropic": 8}


def _normaliser(p_image: Array) -> Array:
    """3x3 matrix taking [u, v, 1] to centred, unit-RMS coordinates (Hartley)."""
    mean = p_image.mean(axis=0)
    scale = float(np.sqrt(((p_image - mean) ** 2).sum(axis=1).mean()))
    scale = scale if scale > 0 else 1.0
    return np.array(
        [[1 / scale, 0, -mean[0] / scale], [0, 1 / scale, -mean[1] / scale], [0, 0, 1.0]]
    )


def homogeneous(p_image: Array) -> Array:
    """N x 3 design rows [u, v, 1]."""
    return np.column_stack([p_image, np.ones(len(p_image))])


def assemble(columns: Array) -> Array:
    """4x3 T_probe_from_image from its 3x3 top block (columns I_x, I_y, I_0)."""
    T = np.zeros((4, 3))
    T[:3, :] = columns
    T[3, 2] = 1.0
    return T


def fit_affine(p_image: Array, p_probe: Array) -> Array:
    N = _normaliser(p_image)
    design = homogeneous(p_image) @ N.T
    coeffs, *_ = np.linalg.lstsq(design, p_probe, rcond=None)
    return assemble(coeffs.T @ N)


def _procrustes(src: Array, dst: Array, with_scale: bool) -> tuple[Array, float, Array]:
    """R, s, t minimising sum |s R src_i + t - dst_i|^2 (Umeyama 1991); src may be planar."""
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    src_c, dst_c = src - mu_s, dst - mu_d
    cov = dst_c.T @ src_c / len(src)
    U, D, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0
    R = U @ S @ Vt
    var_src = float((src_c**2).sum(axis=1).mean())
    s = float(np.trace(np.diag(D) @ S) / var_src) if with_scale else 1.0
    t = mu_d - s * R @ mu_s
    return R, s, t


def _planar(p_image: Array, su: float = 1.0, sv: float = 1.0) -> Array:
    return np.column_stack([su * p_image[:, 0], sv * p_image[:, 1], np.zeros(len(p_image))])


def fit_similarity(p_image: Array, p_probe: Array) -> Array:
    R, s, t = _procrustes(_planar(p_image), p_probe, with_scale=True)
    return assemble(np.column_stack([s * R[:, 0], s * R[:, 1], t]))


def _line_fit(x: Array, y: Array) -> tuple[float, float]:
    """Slope and intercept of y ~ a x + b."""
    xc = x - x.mean()
    denom = float(xc @ xc)
    a = float(xc @ (y - y.mean()) / denom) if denom > 0 else 0.0
    return a, float(y.mean() - a * x.mean())


def fit_anisotropic(
    p_image: Array, p_probe: Array, max_iterations: int = 500, tol: float = 1e-14
) -> Array:
    start = fit_affine(p_image, p_probe)
    su = float(np.linalg.norm(start[:3, 0]))
    sv = float(np.linalg.norm(start[:3, 1]))
    for _ in range(max_iterations):
        R, _, t = _procrustes(_planar(p_image, su, sv), p_probe, with_scale=False)
        local = p_probe @ R  # rows are R^T p: coordinates along the plane's axes
        su_new, _ = _line_fit(p_image[:, 0], local[:, 0])
        sv_new, _ = _line_fit(p_image[:, 1], local[:, 1])
        converged = abs(su_new - su) <= tol * abs(su) and abs(sv_new - sv) <= tol * abs(sv)
        su, sv = su_new, sv_new
        if converged:
            break
    R, _, t = _procrustes(_planar(p_image, su, sv), p_probe, with_scale=False)
    return assemble(np.column_stack([su * R[:, 0], sv * R[:, 1], t]))


FITS: dict[str, Callable[[Array, Array], Array]] = {
    "affine": fit_affine,
    "similarity": fit_similarity,
    "anisotropic": fit_anisotropic,
}


def apply(T_to_from_image: Array, p_image: Array) -> Array:
    """Map N x 2 image points through a 4x3 transform; returns N x 3."""
    return (homogeneous(p_image) @ T_to_from_image.T)[:, :3]


def loo_residuals(model: str, p_image: Array, p_probe: Array) -> Array:
    """Leave-one-out residual (mm) of each point under a fit of all the others."""
    if model == "affine":
        # Exact closed form for a linear least-squares fit: e_i / (1 - h_ii).
        design = homogeneous(p_image) @ _normaliser(p_image).T
        Q, _ = np.linalg.qr(design)
        leverage = (Q**2).sum(axis=1)
        residual = apply(fit_affine(p_image, p_probe), p_image) - p_probe
        with np.errstate(divide="ignore", invalid="ignore"):
            loo = np.linalg.norm(residual, axis=1) / (1.0 - leverage)
        return np.where(leverage < 1 - 1e-12, loo, np.inf)
    out = np.empty(len(p_image))
    fit = FITS[model]
    for i in range(len(p_image)):
        keep = np.arange(len(p_image)) != i
        T = fit(p_image[keep], p_probe[keep])
        out[i] = float(np.linalg.norm(apply(T, p_image[i : i + 1])[0] - p_probe[i]))
    return out


def apply_rigid(T: Array, points: Array) -> Array:
    """Map N x 3 points through a 4x4 rigid transform."""
    return points @ T[:3, :3].T + T[:3, 3]
