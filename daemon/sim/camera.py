"""Simulated depth+colour camera: renders the fluorescent marker on the needle tip.

Colour: a grey sink floor, the needle shaft, the marker as a green disc (anti-aliased by
supersampling), sensor noise. Depth (aligned to colour, 1 unit = 1 mm as on the D435i):
the floor plane and the marker's front surface (a sphere), with Gaussian noise growing with
the square of the range, dropouts, and invalid pixels on the marker's rim. With water in
the sink the marker appears shifted by refraction, as the real one does.
"""

from __future__ import annotations

import time

import cv2
import numpy as np
from numpy.typing import NDArray

from uscal.daemon.calibration.models import apply
from uscal.daemon.capture.frames import CaptureError, DepthColourFrame
from uscal.daemon.sim.world import SimWorld
from uscal.firmware_bridge.sim.physics import Sink

MARKER_BGR = np.array([60.0, 235.0, 120.0])
FLOOR_BGR = np.array([150.0, 140.0, 130.0])
SHAFT_BGR = np.array([95.0, 95.0, 100.0])
REFRACTION_SHIFT_MM = np.array([0.0, 1.2, -4.0])  # apparent shift of the tip under water


class SimCamera:
    """Renders frames of the simulated world; the rng is seeded, so runs repeat."""

    def __init__(
        self, world: SimWorld, sink: Sink | None = None, depth_noise_mm: float = 0.7, seed: int = 0
    ) -> None:
        self.world = world
        self.sink = sink
        self.depth_noise_mm = depth_noise_mm
        self.rng = np.random.default_rng(seed)
        self.frames_rendered = 0
        self.visible = True  # False: the marker is hidden (covered, out of view)
        self.connected = True  # False: the simulated USB cable is out
        self.unplug_after: int | None = None  # the cable comes out after this many more frames
        self.marker_offset_mm = np.zeros(3)  # the marker sits this far off the tip (it slipped)

    def get_status(self) -> dict[str, object]:
        return {"backend": "sim", "frames": self.frames_rendered, "connected": self.connected}

    def check(self) -> None:
        if not self.connected:
            raise CaptureError("the simulated depth camera is unplugged")

    def grab(self, count: int) -> list[DepthColourFrame]:
        frames: list[DepthColourFrame] = []
        for _ in range(count):
            if self.unplug_after is not None:
                self.unplug_after -= 1
                if self.unplug_after < 0:
                    self.connected, self.unplug_after = False, None
            if not self.connected:
                raise CaptureError(
                    f"the simulated depth camera is unplugged ({len(frames)} of {count} frames)"
                )
            frames.append(self.render())
        return frames

    def render(self) -> DepthColourFrame:
        w = self.world
        K = w.intrinsics
        rng = self.rng
        tip = w.tip_camera() + self.marker_offset_mm
        if self.sink is not None and self.sink.wet:
            tip = tip + REFRACTION_SHIFT_MM
        colour = np.empty((K.height, K.width, 3))
        colour[:] = FLOOR_BGR
        depth = np.full((K.height, K.width), w.floor_mm)

        # Needle shaft: from the guide pivot to the tip, drawn as a thin grey line.
        pivot = np.array(w.pivot_image)
        pivot_cam = apply(w.T_camera_from_image, pivot[None, :])[0]
        a = K.project(pivot_cam)
        b = K.project(tip)
        shaft = np.zeros((K.height, K.width), np.uint8)
        cv2.line(shaft, (round(a[0]), round(a[1])), (round(b[0]), round(b[1])), 255, 3, cv2.LINE_AA)
        alpha = shaft[..., None] / 255.0
        colour = colour * (1 - alpha) + SHAFT_BGR * alpha
        depth = np.where(shaft > 128, tip[2] + 2.0, depth)

        if self.visible:
            coverage, surface = self._marker(tip, depth.shape)
            colour = colour * (1 - coverage[..., None]) + MARKER_BGR * coverage[..., None]
            inside = coverage > 0.5
            depth = np.where(inside, surface, depth)
            rim = (coverage > 0.05) & (coverage < 0.6)
            depth = np.where(rim & (rng.random(depth.shape) < 0.5), 0.0, depth)

        sigma = self.depth_noise_mm * (depth / 350.0) ** 2
        depth = depth + rng.normal(size=depth.shape) * sigma
        depth = np.where(rng.random(depth.shape) < 0.03, 0.0, depth)
        colour = colour + rng.normal(0.0, 4.0, colour.shape)
        self.frames_rendered += 1
        return DepthColourFrame(
            colour=np.clip(colour, 0, 255).astype(np.uint8),
            depth=np.clip(np.rint(depth), 0, 65535).astype(np.uint16),
            depth_scale_mm=1.0,
            intrinsics=K,
            timestamp=time.time(),
        )

    def _marker(
        self, centre: NDArray[np.float64], shape: tuple[int, ...]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Pixel coverage of the marker sphere (4x4 supersampled) and its surface depth.

        Both are worked out only in a window around the marker; outside it the coverage is 0
        and the surface (used only where the coverage is above 0.5) is left at the centre depth.
        """
        K = self.world.intrinsics
        r = self.world.marker_radius_mm
        cx, cy = K.project(centre)
        z = float(centre[2])
        r_px = K.fx * r / z
        x0, x1 = int(cx - r_px - 2), int(cx + r_px + 3)
        y0, y1 = int(cy - r_px - 2), int(cy + r_px + 3)
        win_y, win_x = np.mgrid[y0:y1, x0:x1].astype(np.float64)
        sub = (np.arange(4) + 0.5) / 4 - 0.5
        acc = np.zeros_like(win_x)
        for dy in sub:
            for dx in sub:
                acc += ((win_x + dx - cx) ** 2 + (win_y + dy - cy) ** 2) <= r_px**2
        coverage = np.zeros(shape[:2])
        coverage[y0:y1, x0:x1] = acc / 16.0
        rho_mm = np.hypot(win_x - cx, win_y - cy) * z / K.fx
        surface = np.full(shape[:2], z)
        surface[y0:y1, x0:x1] = z - np.sqrt(np.clip(r**2 - rho_mm**2, 0.0, None))
        return coverage, surface
