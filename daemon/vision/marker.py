"""Find the fluorescent marker on the needle tip and put its centre in camera millimetres.

Per frame: HSV colour range, morphological clean-up, blob filtering by area and
circularity, a sub-pixel centroid weighted by each pixel's marker coverage, and the depth
of the marker's centre from the median over its valid depth pixels (each corrected from
the sphere's front surface to its centre). Over frames: outliers rejected, the rest
averaged. Every refusal says what the operator should do.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from uscal.daemon.capture.frames import DepthColourFrame
from uscal.daemon.config import MarkerConfig

Array = NDArray[np.float64]
MIN_CIRCULARITY = 0.55
MOVING_PX = 1.5


class MarkerError(ValueError):
    """No usable marker in the frames; `code` names the kind for UIs and statistics."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code


@dataclass(frozen=True)
class MarkerFix:
    p_camera: Array  # marker (needle tip) centre, mm, camera frame
    pixel: tuple[float, float]  # sub-pixel centroid in the colour image
    depth_pixels: int  # valid depth samples used, all frames
    frames_used: int
    spread_mm: float  # RMS scatter of the per-frame points


def _blob(
    frame: DepthColourFrame, cfg: MarkerConfig
) -> tuple[NDArray[np.uint8], int, int, int, int]:
    hsv = cv2.cvtColor(frame.colour, cv2.COLOR_BGR2HSV)
    mask = cv2.inRange(hsv, np.array(cfg.hsv_low, np.uint8), np.array(cfg.hsv_high, np.uint8))
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, kernel)
    mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, kernel)
    n, labels, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8)
    candidates = []
    for i in range(1, n):
        area = int(stats[i, cv2.CC_STAT_AREA])
        if not cfg.min_area_px <= area <= cfg.max_area_px:
            continue
        comp = (labels == i).astype(np.uint8)
        contours, _ = cv2.findContours(comp, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        perimeter = max(cv2.arcLength(contours[0], True), 1.0)
        circularity = 4 * math.pi * area / perimeter**2
        if circularity >= MIN_CIRCULARITY:
            candidates.append((i, centroids[i]))
    if not candidates:
        raise MarkerError(
            "no_marker",
            "no marker found in the colour image: check that the needle tip is painted, in "
            "view and lit, and that [marker] hsv_low/hsv_high match its colour",
        )
    if len(candidates) > 1:
        where = ", ".join(f"({c[0]:.0f}, {c[1]:.0f})" for _, c in candidates[:4])
        raise MarkerError(
            "several_markers",
            f"{len(candidates)} marker-coloured blobs at {where}: remove other green or "
            "fluorescent objects from the camera's view",
        )
    label = candidates[0][0]
    x, y, w, h = (int(v) for v in stats[label, :4])
    return (labels == label).astype(np.uint8), x, y, w, h


def _coverage(
    colour: NDArray[np.uint8], blob: NDArray[np.uint8], box: tuple[int, int, int, int]
) -> tuple[Array, int, int]:
    """Per-pixel marker coverage in a window around the blob, from local background colour."""
    x, y, w, h = box
    pad = 3
    x0, y0 = max(x - pad, 0), max(y - pad, 0)
    x1, y1 = min(x + w + pad, colour.shape[1]), min(y + h + pad, colour.shape[0])
    win = colour[y0:y1, x0:x1].astype(np.float64)
    inside = blob[y0:y1, x0:x1].astype(bool)
    grown = cv2.dilate(blob[y0:y1, x0:x1], np.ones((5, 5), np.uint8)).astype(bool)
    ring = ~grown
    background = np.median(win[ring], axis=0) if ring.any() else win.min(axis=(0, 1))
    core = cv2.erode(blob[y0:y1, x0:x1], np.ones((3, 3), np.uint8)).astype(bool)
    marker = np.median(win[core if core.any() else inside], axis=0)
    axis = marker - background
    denom = float(axis @ axis)
    if denom <= 0:
        alpha = inside.astype(np.float64)
    else:
        alpha = np.clip((win - background) @ axis / denom, 0.0, 1.0)
        alpha[~grown] = 0.0
    return alpha, x0, y0


def locate_in_frame(
    frame: DepthColourFrame, cfg: MarkerConfig
) -> tuple[Array, tuple[float, float], int]:
    """(marker centre in mm, sub-pixel centroid, valid depth pixels) for one frame."""
    blob, x, y, w, h = _blob(frame, cfg)
    alpha, x0, y0 = _coverage(frame.colour, blob, (x, y, w, h))
    ys, xs = np.mgrid[y0 : y0 + alpha.shape[0], x0 : x0 + alpha.shape[1]]
    total = float(alpha.sum())
    cx, cy = float((alpha * xs).sum() / total), float((alpha * ys).sum() / total)
    K = frame.intrinsics
    depth = frame.depth[y0 : y0 + alpha.shape[0], x0 : x0 + alpha.shape[1]].astype(np.float64)
    depth *= frame.depth_scale_mm
    usable = (alpha > 0.9) & (depth > 0)
    n_valid = int(usable.sum())
    if n_valid < cfg.min_depth_pixels:
        raise MarkerError(
            "no_depth",
            f"only {n_valid} valid depth pixels on the marker (need {cfg.min_depth_pixels}): "
            "check the depth camera's view and lighting, or use a larger marker",
        )
    z_surface = depth[usable]
    rho_mm = np.hypot(xs[usable] - cx, ys[usable] - cy) * z_surface / K.fx
    r = cfg.radius_mm
    z_centre = float(np.median(z_surface + np.sqrt(np.clip(r**2 - rho_mm**2, 0.0, None))))
    if not cfg.min_range_mm <= z_centre <= cfg.max_range_mm:
        raise MarkerError(
            "out_of_range",
            f"marker at {z_centre:.0f} mm, outside the working range "
            f"{cfg.min_range_mm:.0f}-{cfg.max_range_mm:.0f} mm: check the camera bracket",
        )
    return frame.deproject(cx, cy, z_centre), (cx, cy), n_valid


def locate(frames: list[DepthColourFrame], cfg: MarkerConfig) -> MarkerFix:
    """The marker over several frames: per-frame fixes, outliers dropped, the rest averaged."""
    fixes = [locate_in_frame(f, cfg) for f in frames]
    pixels = np.array([f[1] for f in fixes])
    if len(fixes) > 1:
        pixel_spread = float(np.max(np.linalg.norm(pixels - np.median(pixels, axis=0), axis=1)))
        if pixel_spread > MOVING_PX:
            raise MarkerError(
                "moving",
                f"the marker moved {pixel_spread:.1f} px between frames: hold the needle still "
                "and capture again",
            )
    points = np.array([f[0] for f in fixes])
    median = np.median(points, axis=0)
    dist = np.linalg.norm(points - median, axis=1)
    mad = float(np.median(np.abs(dist - np.median(dist))))
    keep = dist <= max(np.median(dist) + 3.5 * 1.4826 * mad, 0.5)
    kept = points[keep]
    mean = kept.mean(axis=0)
    return MarkerFix(
        p_camera=mean,
        pixel=(float(pixels[keep, 0].mean()), float(pixels[keep, 1].mean())),
        depth_pixels=int(sum(f[2] for f, k in zip(fixes, keep, strict=True) if k)),
        frames_used=int(keep.sum()),
        spread_mm=float(np.sqrt(((kept - mean) ** 2).sum(axis=1).mean())),
    )
