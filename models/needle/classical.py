"""Classical needle tip detector (the baseline): threshold, largest component, line fit."""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from uscal.models.needle.tip import TipResult, tip_from_mask

MIN_CONTRAST = 6.0  # needle peak over the background, in robust sigmas


def find_tip(image: NDArray[np.uint8], insertion: str = "auto") -> TipResult:
    """The needle tip in an 8-bit grey US image (col, row in its own pixels)."""
    grey8 = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    grey = np.asarray(cv2.GaussianBlur(grey8.astype(np.float64), (0, 0), 1.0), np.float64)
    background = float(np.median(grey))
    sigma = 1.4826 * float(np.median(np.abs(grey - background))) + 1e-6
    peak = float(np.percentile(grey, 99.8))
    if (peak - background) / sigma < MIN_CONTRAST:
        return TipResult(False, reason="no needle echo above the background: is the sink full?")
    threshold = background + 0.45 * (peak - background)
    mask = np.asarray(
        cv2.morphologyEx(
            (grey > threshold).astype(np.uint8), cv2.MORPH_OPEN, np.ones((2, 2), np.uint8)
        ),
        np.uint8,
    )
    # The sink floor is a full-width band: a needle never spans the whole image width.
    rows_full = mask.mean(axis=1) > 0.6
    mask[rows_full] = 0
    raw = np.asarray(cv2.GaussianBlur(grey8.astype(np.float64), (0, 0), 0.5), np.float64)
    return tip_from_mask(raw, mask, insertion)
