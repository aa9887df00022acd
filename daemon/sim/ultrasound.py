"""Simulated US frame grabber: a needle in water as a linear probe shows it.

The shaft is a bright line whose profile across is Gaussian and whose end is a blurred
step placed exactly at the true tip (so the tip is where the echo falls to half); below it
fade reverberation copies (the comet tail); the sink floor gives a bright band; speckle,
time-gain and depth-dependent blur on top. Without water the probe sees only noise.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import NDArray

from uscal.daemon.capture.frames import CaptureError
from uscal.daemon.sim.world import SimWorld
from uscal.firmware_bridge.sim.physics import Sink
from uscal.models.needle.synth import erfc


class SimUltrasound:
    def __init__(
        self, world: SimWorld, sink: Sink | None = None, tip_blur_px: float = 1.2, seed: int = 0
    ) -> None:
        self.world = world
        self.sink = sink
        self.tip_blur_px = tip_blur_px
        self.rng = np.random.default_rng(seed)
        self.frames_rendered = 0
        self.connected = True  # False: the simulated grabber is unplugged
        self.frozen = False  # True: the US machine's freeze button is on
        self._last: NDArray[np.uint8] | None = None

    def get_status(self) -> dict[str, object]:
        return {"backend": "sim", "frames": self.frames_rendered, "connected": self.connected}

    def check(self) -> None:
        if not self.connected:
            raise CaptureError("the simulated US grabber is unplugged")

    def grab(self, count: int) -> list[NDArray[np.uint8]]:
        """Full grabber frames (the crop is applied by the capture layer)."""
        self.check()
        if self.frozen and self._last is not None:
            return [self._last.copy() for _ in range(count)]
        frames = [self.render() for _ in range(count)]
        self._last = frames[-1]
        return frames

    def render(self) -> NDArray[np.uint8]:
        w = self.world
        rng = self.rng
        cx, cy, cw, ch = w.crop
        ys, xs = np.mgrid[0:ch, 0:cw].astype(np.float64)
        img = 0.04 + 0.02 * rng.random((ch, cw))
        if self.sink is None or self.sink.full:
            img = img + self._needle(xs, ys) + self._floor(ys)
            speckle = rng.rayleigh(1.0 / math.sqrt(math.pi / 2), (ch, cw))
            img = img * (0.75 + 0.25 * speckle)
        gain = 0.9 + 0.25 * (ys / ch)  # time-gain compensation
        img = img * gain
        near, far = cv2.GaussianBlur(img, (0, 0), 0.6), cv2.GaussianBlur(img, (0, 0), 1.4)
        depth_w = ys / ch
        img = near * (1 - depth_w) + far * depth_w
        frame = np.zeros((w.grab_size[1], w.grab_size[0]), np.float64)
        frame[cy : cy + ch, cx : cx + cw] = img
        self.frames_rendered += 1
        return np.clip(frame * 255.0 + rng.normal(0, 1.5, frame.shape), 0, 255).astype(np.uint8)

    def _needle(self, xs: NDArray[np.float64], ys: NDArray[np.float64]) -> NDArray[np.float64]:
        w = self.world
        pose = w.pose
        tip = np.array(pose.tip_image) + np.array(w.origin_px)  # cropped pixels
        d = np.array(pose.direction)
        n = np.array([-d[1], d[0]])
        out = np.zeros_like(xs)
        for k, amplitude in enumerate((0.85, 0.35, 0.18, 0.09)):
            shift = np.array([0.0, 3.2 * k])  # reverberations lie deeper, along the beam
            rx, ry = xs - tip[0] - shift[0], ys - tip[1] - shift[1]
            along = rx * d[0] + ry * d[1]  # <= 0 behind the tip
            across = rx * n[0] + ry * n[1]
            step = 0.5 * erfc(along / (math.sqrt(2) * self.tip_blur_px))
            out += amplitude * np.exp(-(across**2) / (2 * 0.9**2)) * step
        return out

    def _floor(self, ys: NDArray[np.float64]) -> NDArray[np.float64]:
        floor_row = self.world.crop[3] - 14.0
        return 0.5 * np.exp(-((ys - floor_row) ** 2) / (2 * 2.0**2))
