"""Hypothesis strategies shared by the parser and solver tests."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

from uscal.daemon.calibration.decompose import rotation_from_quaternion


@st.composite
def rotations(draw: st.DrawFn) -> np.ndarray:
    q = np.array(draw(st.lists(st.floats(-1, 1), min_size=4, max_size=4)))
    if np.linalg.norm(q) < 1e-3:
        q = np.array([0.0, 0.0, 0.0, 1.0])
    return rotation_from_quaternion(q)


@st.composite
def image_points(draw: st.DrawFn, min_n: int = 4, max_n: int = 30) -> np.ndarray:
    """Well-spread, distinct image points in px (spread ratio >= 0.1, >= 2 px apart)."""
    n = draw(st.integers(min_n, max_n))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    while True:
        pts = np.column_stack([rng.uniform(-120, 120, n), rng.uniform(0, 240, n)])
        s = np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False)
        d = np.linalg.norm(pts[:, None] - pts[None], axis=2) + np.eye(n) * 1e9
        if s[1] / s[0] >= 0.1 and d.min() >= 2.0:
            return pts


@st.composite
def transforms(draw: st.DrawFn, model: str) -> np.ndarray:
    """A random T_probe_from_image of the given model's family."""
    R = draw(rotations())
    t = np.array(draw(st.lists(st.floats(-100, 100), min_size=3, max_size=3)))
    if model == "affine":
        cols = np.array(draw(st.lists(st.floats(-1, 1), min_size=6, max_size=6))).reshape(3, 2)
        if np.linalg.svd(cols, compute_uv=False)[1] < 0.05:
            cols = R[:, :2] * 0.35
    else:
        su = draw(st.floats(0.05, 1.0))
        sv = su if model == "similarity" else draw(st.floats(0.05, 1.0))
        cols = np.column_stack([su * R[:, 0], sv * R[:, 1]])
    T = np.zeros((4, 3))
    T[:3, :2] = cols
    T[:3, 2] = t
    T[3, 2] = 1.0
    return T


@st.composite
def rigid(draw: st.DrawFn) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = draw(rotations())
    T[:3, 3] = draw(st.lists(st.floats(-500, 500), min_size=3, max_size=3))
    return T
