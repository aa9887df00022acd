"""Frame types the capture backends hand to the vision code."""

from __future__ import annotations

import logging
from collections.abc import Callable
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


Deprojector = Callable[[float, float, float], NDArray[np.float64]]


@dataclass(frozen=True)
class DepthColourFrame:
    """One colour image (BGR) with its depth aligned to it (uint16, `depth_scale_mm` per unit).

    `deprojector`, when a backend gives one, is the camera library's own pixel-to-point
    function (lens model included); otherwise the pinhole `intrinsics` deproject.
    """

    colour: NDArray[np.uint8]
    depth: NDArray[np.uint16]
    depth_scale_mm: float
    intrinsics: Intrinsics
    timestamp: float
    deprojector: Deprojector | None = None

    def deproject(self, x: float, y: float, z_mm: float) -> NDArray[np.float64]:
        """Camera-frame point (mm) of colour pixel (x, y) at depth z (mm)."""
        if self.deprojector is not None:
            return self.deprojector(x, y, z_mm)
        return self.intrinsics.deproject(x, y, z_mm)


class CaptureError(RuntimeError):
    """A device that cannot deliver frames (unplugged, frozen, not found), with the remedy."""


def lost_device(log: logging.Logger, reason: str) -> CaptureError:
    """The error for a device that stopped delivering (logged once here); the backends
    reopen it on their next grab or check."""
    message = f"{reason}: is it unplugged? It is reopened when it returns"
    log.warning("%s", message)
    return CaptureError(message)
