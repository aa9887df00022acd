"""Synthetic B-mode images of a needle in a water sink, with exact masks and tip positions.

What is drawn, and why (a sonographer's checklist for a needle in water):
- water is nearly anechoic: a dark image with electronic noise;
- tissue-like scatterers (a phantom pad, sediment) give speckle: Rayleigh-distributed
  brightness, correlated over ~1 px axially and ~2 px laterally;
- the needle shaft is a bright specular line, dimmer the steeper it is, with a brighter tip
  (the bevel); its echo ends at the tip as a blurred step placed exactly at the true tip;
- reverberations inside the needle make fading copies below it (the comet tail);
- the needle shadows what lies beneath it;
- the sink floor gives a bright band, walls and the probe bracket give short bright lines;
- gain, time-gain compensation and log-compression vary; blur grows with depth;
- a share of images have no needle at all.

`render` returns the 8-bit image, the needle mask (pixels within the shaft's half width)
and the tip; nothing else in the image is labelled needle, reverberations included.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Sample:
    image: NDArray[np.uint8]
    mask: NDArray[np.uint8]  # 1 on the needle shaft
    tip: tuple[float, float] | None  # (col, row), None without a needle
    direction: tuple[float, float] | None  # unit insertion direction, image coordinates
    insertion: str  # "left" or "right": the side the needle comes from


def erfc(x: Array) -> Array:
    """Complementary error function (Abramowitz-Stegun 7.1.26, |error| < 1.5e-7)."""
    z = np.abs(x)
    t = 1.0 / (1.0 + 0.3275911 * z)
    poly = t * (
        0.254829592 + t * (-0.284496736 + t * (1.421413741 + t * (-1.453152027 + t * 1.061405429)))
    )
    e = poly * np.exp(-z * z)
    return np.asarray(np.where(x >= 0, e, 2.0 - e), np.float64)


def _speckle(rng: np.random.Generator, shape: tuple[int, int]) -> Array:
    """Unit-mean speckle: Rayleigh amplitude, correlated more laterally than axially."""
    re = cv2.GaussianBlur(rng.normal(size=shape), (0, 0), sigmaX=1.6, sigmaY=0.8)
    im = cv2.GaussianBlur(rng.normal(size=shape), (0, 0), sigmaX=1.6, sigmaY=0.8)
    amp = np.hypot(re, im)
    return np.asarray(amp / amp.mean(), np.float64)


def _region(rng: np.random.Generator, shape: tuple[int, int]) -> Array:
    """A soft-edged scattering region: a pad along the bottom, or a blob."""
    h, w = shape
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    if rng.random() < 0.5:
        top = rng.uniform(0.45, 0.85) * h + 8 * np.sin(
            xs / w * rng.uniform(1, 5) + rng.uniform(0, 6)
        )
        inside = ys > top
    else:
        cx, cy = rng.uniform(0.1, 0.9) * w, rng.uniform(0.2, 0.9) * h
        ax, ay = rng.uniform(0.1, 0.4) * w, rng.uniform(0.08, 0.3) * h
        inside = ((xs - cx) / ax) ** 2 + ((ys - cy) / ay) ** 2 < 1
    return np.asarray(cv2.GaussianBlur(inside.astype(np.float64), (0, 0), 2.0), np.float64)


def _line(xs: Array, ys: Array, p0: Array, p1: Array, width: float) -> Array:
    """A bright segment p0-p1 with a Gaussian cross profile."""
    d = p1 - p0
    length = float(np.hypot(*d)) or 1.0
    d = d / length
    rx, ry = xs - p0[0], ys - p0[1]
    along = rx * d[0] + ry * d[1]
    across = -rx * d[1] + ry * d[0]
    inside = np.clip(np.minimum(along, length - along) + 0.5, 0.0, 1.0)
    return np.asarray(np.exp(-(across**2) / (2 * width**2)) * inside, np.float64)


def _entry_point(tip: Array, d: Array, shape: tuple[int, int]) -> Array:
    """Where the shaft through `tip` along -d leaves the image."""
    h, w = shape
    ts = []
    for lim, comp in ((0.0, 0), (w - 1.0, 0), (0.0, 1), (h - 1.0, 1)):
        if abs(d[comp]) > 1e-9:
            t = (tip[comp] - lim) / d[comp]
            if t > 0:
                p = tip - t * d
                if -0.5 <= p[0] <= w - 0.5 and -0.5 <= p[1] <= h - 0.5:
                    ts.append(t)
    return np.asarray(tip - min(ts) * d) if ts else np.asarray(tip - 40 * d)


def render(
    rng: np.random.Generator,
    shape: tuple[int, int] = (256, 256),
    needle: bool | None = None,
    insertion: str | None = None,
) -> Sample:
    """One random image; `needle` and `insertion` fix those choices when given."""
    h, w = shape
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    has_needle = bool(rng.random() > 0.15) if needle is None else needle
    side = insertion or ("left" if rng.random() < 0.5 else "right")

    water = rng.uniform(0.01, 0.05) + 0.01 * rng.random(shape)
    echoes = np.zeros(shape)  # everything a needle above can shadow
    if rng.random() < 0.6:
        echoes += _region(rng, shape) * rng.uniform(0.1, 0.35) * _speckle(rng, shape)

    # The sink floor, a wall or bracket plate (near-horizontal: a reflector must face the
    # beam to echo), and short bracket echoes.
    if rng.random() < 0.7:
        floor = rng.uniform(0.75, 0.97) * h
        echoes += rng.uniform(0.3, 0.8) * np.exp(
            -((ys - floor) ** 2) / (2 * rng.uniform(1, 3) ** 2)
        )
    if rng.random() < 0.3:
        y0 = rng.uniform(0.3, 0.95) * h
        tilt = rng.uniform(-0.12, 0.12) * w
        echoes += rng.uniform(0.15, 0.5) * _line(
            xs, ys, np.array([-1.0, y0]), np.array([w + 1.0, y0 + tilt]), rng.uniform(1, 2)
        )
    for _ in range(rng.integers(0, 3)):
        p0 = np.array([rng.uniform(0, w), rng.uniform(0.05, 0.95) * h])
        p1 = p0 + np.array([rng.uniform(6, 25) * rng.choice([-1, 1]), rng.normal(0, 1)])
        echoes += rng.uniform(0.2, 0.6) * _line(xs, ys, p0, p1, 1.0)
    img = water + echoes

    mask = np.zeros(shape, np.uint8)
    tip_out: tuple[float, float] | None = None
    dir_out: tuple[float, float] | None = None
    if has_needle:
        angle = math.radians(rng.uniform(8, 60))
        d = np.array([math.cos(angle), math.sin(angle)])
        if side == "right":
            d[0] = -d[0]
        tip = np.array([rng.uniform(0.25, 0.85) * w, rng.uniform(0.15, 0.8) * h])
        if side == "right":
            tip[0] = w - tip[0]
        entry = _entry_point(tip, d, shape)
        length = float(np.hypot(*(tip - entry)))
        width = rng.uniform(0.7, 1.3)
        blur = rng.uniform(0.7, 1.8)
        amp = rng.uniform(0.55, 1.0) * (1.1 - 0.5 * math.sin(angle))
        rx, ry = xs - tip[0], ys - tip[1]
        along = rx * d[0] + ry * d[1]  # <= 0 behind the tip
        across = -rx * d[1] + ry * d[0]
        inside_image = along > -length - 2
        shaft = np.exp(-(across**2) / (2 * width**2)) * 0.5 * erfc(along / (math.sqrt(2) * blur))
        bevel = 1.0 + rng.uniform(0.1, 0.5) * np.exp(-((along + 2.0) ** 2) / 4.0)
        wobble = 1.0 + 0.15 * np.sin(along / rng.uniform(4, 12) + rng.uniform(0, 6))
        needle_echo = amp * shaft * bevel * wobble * inside_image
        # Shadow: echoes straight below the shaft (along the beam) are weakened; soft edges.
        x_lo, x_hi = sorted((float(entry[0]), float(tip[0])))
        shaft_row = tip[1] + (xs - tip[0]) * d[1] / d[0]
        shadowed = ((xs >= x_lo) & (xs <= x_hi) & (ys > shaft_row + 2.5)).astype(np.float64)
        shadow = cv2.GaussianBlur(shadowed, (0, 0), 2.0) * rng.uniform(0.4, 0.75)
        img = water + echoes * (1.0 - shadow)
        tail = np.zeros(shape)
        spacing = rng.uniform(2.5, 4.5)
        for k, a in enumerate((rng.uniform(0.25, 0.45), rng.uniform(0.1, 0.25), 0.08), 1):
            tail += a * np.roll(needle_echo, round(k * spacing), axis=0) * (ys > k * spacing)
        img = img + needle_echo + tail
        mask = ((np.abs(across) <= max(width, 1.0)) & (along <= 0) & inside_image).astype(np.uint8)
        tip_out = (float(tip[0]), float(tip[1]))
        dir_out = (float(d[0]), float(d[1]))

    # Gain, time-gain compensation, log-like compression, blur growing with depth, noise.
    tgc = 1.0 + rng.uniform(-0.2, 0.5) * ys / h
    img = np.clip(img * rng.uniform(0.7, 1.4) * tgc, 0, None) ** rng.uniform(0.6, 1.0)
    near = cv2.GaussianBlur(img, (0, 0), 0.5)
    far = cv2.GaussianBlur(img, (0, 0), rng.uniform(1.0, 1.8))
    img = near * (1 - ys / h) + far * (ys / h)
    img = img * 255.0 + rng.normal(0, rng.uniform(0.5, 3.0), shape)
    return Sample(np.clip(img, 0, 255).astype(np.uint8), mask, tip_out, dir_out, side)


def batch(seed: int, count: int, shape: tuple[int, int] = (256, 256)) -> list[Sample]:
    """`count` images from one seed (training, validation and held-out sets use others)."""
    rng = np.random.default_rng(seed)
    return [render(rng, shape) for _ in range(count)]
