"""Frame types the capture backends hand to the vision code."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of the colour stream (depth is aligned to it), no distortion."""

    width: int
    height: int
    fx: float
    fy: float
    ppx: float
    ppy: float

    def deproject(self, x: float, y: float, z_mm: float) -> NDArray[np.float64]:
        """Camera-frame point (mm) of pixel (x, y) at depth z, as rs2_deproject_pixel_to_point."""
        return np.array([(x - self.ppx) / self.fx * z_mm, (y - self.ppy) / self.fy * z_mm, z_mm])

    def project(self, p_camera: NDArray[np.float64]) -> tuple[float, float]:
        x, y, z = (float(v) for v in p_camera)
        return self.fx * x / z + self.ppx, self.fy * y / z + self.ppy


@dataclass(frozen=True)
class DepthColourFrame:
    """One colour image (BGR) with its depth aligned to it (uint16, `depth_scale_mm` per unit)."""

    colour: NDArray[np.uint8]
    depth: NDArray[np.uint16]
    depth_scale_mm: float
    intrinsics: Intrinsics
    timestamp: float


class CaptureError(RuntimeError):
    """A device that cannot deliver frames (unplugged, frozen, not found), with the remedy."""
