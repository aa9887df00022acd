"""What every needle detector returns, and the shared geometry of tip finding.

From a needle mask: a line fit (cv2.fitLine), the tip as the end that entered the image
first along the insertion direction, then sub-pixel refinement along the axis where the
echo falls to half of the shaft's level.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
MAX_GAP_PX = 30.0  # collinear mask pieces closer than this are one needle


@dataclass(frozen=True)
class TipResult:
    found: bool
    tip: tuple[float, float] | None = None  # (col, row) in the given image's pixels
    direction: tuple[float, float] | None = None  # unit insertion direction
    confidence: float = 0.0
    reason: str = ""


def sample(image: Array, points: Array) -> Array:
    """Bilinear samples of `image` at N x 2 (col, row) points (edges clamped)."""
    h, w = image.shape
    x = np.clip(points[:, 0], 0, w - 1.001)
    y = np.clip(points[:, 1], 0, h - 1.001)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    return np.asarray(
        image[y0, x0] * (1 - fx) * (1 - fy)
        + image[y0, x0 + 1] * fx * (1 - fy)
        + image[y0 + 1, x0] * (1 - fx) * fy
        + image[y0 + 1, x0 + 1] * fx * fy,
        dtype=np.float64,
    )


def orient(
    direction: Array,
    ends: tuple[Array, Array],
    shape: tuple[int, int],
    insertion: str,
) -> Array:
    """The insertion direction: pointing from the entry end toward the tip."""
    if insertion == "left":
        return direction if direction[0] >= 0 else -direction
    if insertion == "right":
        return direction if direction[0] <= 0 else -direction
    h, w = shape

    def border_distance(p: Array) -> float:
        return float(min(p[0], p[1], w - 1 - p[0], h - 1 - p[1]))

    start, end = ends  # start = centre - ..., end = centre + ... along `direction`
    return direction if border_distance(start) <= border_distance(end) else -direction


def tip_from_mask(
    image: Array, mask: NDArray[np.uint8], insertion: str, min_length_px: float = 15.0
) -> TipResult:
    """Line fit on the largest needle component, the tip end, and its sub-pixel refinement."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 1:
        return TipResult(
            False,
            reason="no needle in the image: is the sink full and the needle in the image plane?",
        )
    areas = stats[1:, cv2.CC_STAT_AREA]
    order = [int(i) + 1 for i in np.argsort(areas)[::-1]]
    pts = _points(labels, order[0])
    c, d = _fit(pts)
    # A needle crossing a reflector or a speckle edge can break into collinear pieces close
    # to each other: those are the same needle. Anything else large is a second echo.
    others = []
    for label in order[1:]:
        piece = _points(labels, label)
        across_piece = np.abs((piece - c) @ np.array([-d[1], d[0]]))
        s_all, s_piece = (pts - c) @ d, (piece - c) @ d
        gap = max(s_piece.min() - s_all.max(), s_all.min() - s_piece.max(), 0.0)
        if np.median(across_piece) < 2.0 and gap < MAX_GAP_PX:
            pts = np.vstack([pts, piece])
        else:
            others.append(len(piece))
    c, d = _fit(pts)
    along = (pts - c) @ d
    across = (pts - c) @ np.array([-d[1], d[0]])
    length = float(along.max() - along.min())
    if length < min_length_px:
        return TipResult(False, reason=f"needle-like echo only {length:.0f} px long: not a needle")
    if others and max(others) > 0.5 * len(pts):
        return TipResult(
            False, reason="two needle-like echoes: remove the second object or reflector"
        )
    c = c + recentre_across(image, c, d, float(along.min()), float(along.max()))
    ends = (c + d * along.min(), c + d * along.max())
    d = orient(d, ends, image.shape, insertion)
    s_end = float(((pts - c) @ d).max())
    tip_s = refine_along_axis(image, c, d, s_end)
    tip = c + d * tip_s
    straightness = float(np.sqrt(np.mean(across**2)))
    confidence = float(np.clip(1.0 - straightness / 4.0, 0.0, 1.0) * min(1.0, length / 40.0))
    return TipResult(True, (float(tip[0]), float(tip[1])), (float(d[0]), float(d[1])), confidence)


def _points(labels: NDArray[np.int32] | cv2.typing.MatLike, label: int) -> NDArray[np.float32]:
    ys, xs = np.nonzero(labels == label)
    return np.column_stack([xs, ys]).astype(np.float32)


def _fit(pts: NDArray[np.float32]) -> tuple[Array, Array]:
    """Centre and unit direction of the robust line through `pts`."""
    vx, vy, x0, y0 = cv2.fitLine(pts, cv2.DIST_HUBER, 0, 0.01, 0.01).ravel()
    return np.array([x0, y0], np.float64), np.array([vx, vy], np.float64)


def recentre_across(image: Array, c: Array, d: Array, s0: float, s1: float) -> Array:
    """Offset onto the shaft's brightest ridge: the mask's centre line is pulled toward the
    reverberations below it."""
    n = np.array([-d[1], d[0]])
    offsets = np.arange(-4.0, 4.01, 0.25)
    s = np.linspace(s0 + 0.2 * (s1 - s0), s1 - 0.2 * (s1 - s0), 24)
    profile = np.array([sample(image, c + np.outer(s, d) + k * n).mean() for k in offsets])
    i = int(np.argmax(profile))
    if 0 < i < len(offsets) - 1:
        a, b, e = profile[i - 1], profile[i], profile[i + 1]
        denom = a - 2 * b + e
        shift = offsets[i] + (0.5 * (a - e) / denom * 0.25 if denom != 0 else 0.0)
    else:
        shift = offsets[i]
    return np.asarray(n * shift)


def refine_along_axis(image: Array, c: Array, d: Array, s_end: float) -> float:
    """Where the axial echo profile falls to half the shaft's level, near `s_end`."""
    s = np.arange(s_end - 20.0, s_end + 8.0, 0.1)
    n = np.array([-d[1], d[0]])
    profile = np.mean([sample(image, c + np.outer(s, d) + k * n) for k in (-0.5, 0.0, 0.5)], axis=0)
    shaft = float(np.median(profile[(s >= s_end - 14) & (s <= s_end - 4)]))
    background = float(np.median(profile[s >= s_end + 4])) if (s >= s_end + 4).any() else 0.0
    half = background + 0.5 * (shaft - background)
    start = int(np.searchsorted(s, s_end - 4))
    below = np.flatnonzero(profile[start:] < half)
    if below.size == 0:
        return s_end
    i = start + int(below[0])
    if i == 0:
        return float(s[0])
    p0, p1 = profile[i - 1], profile[i]
    frac = (p0 - half) / (p0 - p1) if p0 != p1 else 0.0
    return float(s[i - 1] + frac * (s[i] - s[i - 1]))
