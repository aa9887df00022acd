"""The RealSense backend on synthetic frames pushed through `rs.software_device`.

A D435i-like device: the depth imager and the colour camera have their own intrinsics and
sit 15 mm apart, so librealsense's align really reprojects. The scene is a marker sphere
above the sink floor, ray-cast into both cameras; the marker comes back through align,
filters, the marker finder and `rs2_deproject_pixel_to_point`.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from uscal.daemon.capture.frames import CaptureError
from uscal.daemon.capture.realsense import RealSenseCamera
from uscal.daemon.config import CameraConfig, MarkerConfig
from uscal.daemon.vision.marker import locate

rs = pytest.importorskip("pyrealsense2", reason="pyrealsense2 needs libusb-1.0-0")

W, H = 640, 480
BASELINE_MM = 15.0  # colour camera to the depth imager, along x
RADIUS_MM = 2.0
FLOOR_MM = 440.0


def _intrinsics(fx: float, ppx: float, ppy: float) -> Any:
    i = rs.intrinsics()
    i.width, i.height, i.fx, i.fy, i.ppx, i.ppy = W, H, fx, fx, ppx, ppy
    i.model = rs.distortion.none
    i.coeffs = [0.0] * 5
    return i


DEPTH_K = (385.0, 321.0, 238.0)
COLOUR_K = (615.0, 320.5, 240.5)


def _rays(fx: float, ppx: float, ppy: float, ss: int) -> np.ndarray:
    """Unit-z ray directions of each pixel, ss x ss supersampled: shape (H, W, ss*ss, 3)."""
    sub = (np.arange(ss) + 0.5) / ss - 0.5
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float64)
    dx, dy = np.meshgrid(sub, sub)
    u = xs[..., None] + dx.ravel()
    v = ys[..., None] + dy.ravel()
    return np.stack([(u - ppx) / fx, (v - ppy) / fx, np.ones_like(u)], axis=-1)


def _hit_sphere(rays: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Depth z of the first hit of each ray with the sphere (inf where it misses)."""
    a = (rays**2).sum(-1)
    b = -2 * (rays @ centre)
    c = centre @ centre - RADIUS_MM**2
    disc = b * b - 4 * a * c
    t = (-b - np.sqrt(np.clip(disc, 0, None))) / (2 * a)
    return np.where(disc >= 0, t, np.inf)


class Scene:
    """The marker at `p_colour` (mm, colour camera frame), ray-cast once into both streams;
    each frame adds fresh sensor noise."""

    def __init__(self, p_colour: np.ndarray) -> None:
        self.p_colour = p_colour
        self.rng = np.random.default_rng(5)
        p_depth = p_colour + np.array([BASELINE_MM, 0.0, 0.0])  # the depth imager is left
        rays = _rays(*DEPTH_K, ss=1)[:, :, 0, :]
        self.z = np.minimum(_hit_sphere(rays, p_depth), FLOOR_MM)
        rays = _rays(*COLOUR_K, ss=4)
        coverage = np.isfinite(_hit_sphere(rays, p_colour)).mean(-1)[..., None]
        marker, floor = np.array([60.0, 235.0, 120.0]), np.array([130.0, 140.0, 150.0])
        self.bgr = floor * (1 - coverage) + marker * coverage

    def depth(self) -> np.ndarray:
        z = self.z + self.rng.normal(0.0, 1.0, self.z.shape) * 0.6 * (self.z / 350.0) ** 2
        return np.clip(np.rint(z), 0, 65535).astype(np.uint16)

    def colour(self) -> np.ndarray:
        img = self.bgr + self.rng.normal(0, 3.0, self.bgr.shape)
        return np.clip(img, 0, 255).astype(np.uint8)


class SoftwareD435:
    """A software device with a depth and a colour sensor feeding one syncer."""

    def __init__(self) -> None:
        self.device = rs.software_device()
        self.depth_sensor = self.device.add_sensor("Stereo Module")
        self.colour_sensor = self.device.add_sensor("RGB Camera")
        self.depth_profile = self.depth_sensor.add_video_stream(
            self._stream(rs.stream.depth, 0, 2, rs.format.z16, _intrinsics(*DEPTH_K))
        )
        self.colour_profile = self.colour_sensor.add_video_stream(
            self._stream(rs.stream.color, 1, 3, rs.format.bgr8, _intrinsics(*COLOUR_K))
        )
        self.depth_sensor.add_read_only_option(rs.option.depth_units, 0.001)
        extrinsics = rs.extrinsics()
        extrinsics.rotation = [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0]
        extrinsics.translation = [-BASELINE_MM / 1000.0, 0.0, 0.0]  # depth -> colour, metres
        self.depth_profile.register_extrinsics_to(self.colour_profile, extrinsics)
        self.device.create_matcher(rs.matchers.dlr_c)
        self.syncer = rs.syncer()
        self.depth_sensor.open(self.depth_profile)
        self.colour_sensor.open(self.colour_profile)
        self.depth_sensor.start(self.syncer)
        self.colour_sensor.start(self.syncer)
        self.scene: Scene | None = None
        self.streaming = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._push, daemon=True)
        self._thread.start()

    @staticmethod
    def _stream(kind: Any, uid: int, bpp: int, fmt: Any, intr: Any) -> Any:
        s = rs.video_stream()
        s.type, s.index, s.uid = kind, 0, uid
        s.width, s.height, s.fps, s.bpp, s.fmt, s.intrinsics = W, H, 30, bpp, fmt, intr
        return s

    def _push(self) -> None:
        n = 0
        while not self._stop.is_set():
            if not self.streaming.is_set() or self.scene is None:
                time.sleep(0.01)
                continue
            depth, colour = self.scene.depth(), self.scene.colour()
            for sensor, profile, pixels, bpp in (
                (self.depth_sensor, self.depth_profile, depth, 2),
                (self.colour_sensor, self.colour_profile, colour, 3),
            ):
                frame = rs.software_video_frame()
                frame.pixels, frame.bpp, frame.stride = pixels, bpp, W * bpp
                frame.timestamp, frame.frame_number = n * 33.3, n
                frame.domain = rs.timestamp_domain.hardware_clock
                frame.profile = profile.as_video_stream_profile()
                sensor.on_video_frame(frame)
            n += 1
            time.sleep(1 / 30)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        for sensor in (self.depth_sensor, self.colour_sensor):
            with contextlib.suppress(RuntimeError):
                sensor.stop()
            with contextlib.suppress(RuntimeError):
                sensor.close()


@pytest.fixture
def d435() -> Iterator[SoftwareD435]:
    dev = SoftwareD435()
    try:
        yield dev
    finally:
        dev.close()


def _camera(d435: SoftwareD435, **cfg: Any) -> RealSenseCamera:
    return RealSenseCamera(CameraConfig(timeout_s=0.5, **cfg), open_source=lambda: d435.syncer)


MARKER = MarkerConfig(radius_mm=RADIUS_MM)


@pytest.mark.parametrize(
    "p_colour", [(0.0, 0.0, 350.0), (25.0, -18.0, 330.0), (-40.0, 30.0, 380.0)]
)
def test_marker_comes_back_through_align_and_deprojection(
    d435: SoftwareD435, p_colour: tuple[float, float, float]
) -> None:
    truth = np.array(p_colour)
    d435.scene = Scene(truth)
    d435.streaming.set()
    frames = _camera(d435).grab(5)
    assert len(frames) == 5
    assert frames[0].depth_scale_mm == pytest.approx(1.0)
    assert frames[0].intrinsics.fx == COLOUR_K[0]
    fix = locate(frames, MARKER)
    error = np.linalg.norm(fix.p_camera - truth)
    assert error < 0.5, f"{fix.p_camera} vs {truth}: {error:.2f} mm"


@pytest.mark.parametrize(
    ("filters", "bias_sign"), [({"spatial_filter": True}, 1.0), ({"temporal_filter": True}, -1.0)]
)
def test_depth_filters_bias_a_small_marker_which_is_why_they_are_off(
    d435: SoftwareD435, filters: dict[str, bool], bias_sign: float
) -> None:
    truth = np.array([25.0, -18.0, 330.0])
    d435.scene = Scene(truth)
    d435.streaming.set()
    fix = locate(_camera(d435, **filters).grab(5), MARKER)
    assert bias_sign * (fix.p_camera[2] - truth[2]) > 0.7
    assert not CameraConfig().spatial_filter and not CameraConfig().temporal_filter


def test_align_matters_without_it_the_marker_is_misplaced() -> None:
    # The depth image alone puts the marker 15 mm * fx / z ~ 16 px away from the colour blob.
    scene = Scene(np.array([0.0, 0.0, 350.0]))
    depth = scene.depth()
    row = depth[240]
    colour_col = 320.5
    depth_col = float(np.argmin(row))
    assert abs(depth_col - colour_col) > 10


def test_lost_frames_raise_and_the_camera_recovers(d435: SoftwareD435) -> None:
    d435.scene = Scene(np.array([5.0, 5.0, 360.0]))
    camera = _camera(d435)
    d435.streaming.set()
    assert len(camera.grab(2)) == 2
    d435.streaming.clear()  # the USB cable comes out
    time.sleep(0.2)
    with pytest.raises(CaptureError, match=r"no frames from the RealSense camera .* unplugged"):
        camera.grab(2)
    assert camera.get_status()["connected"] is False
    d435.streaming.set()
    frames = camera.grab(3)
    assert len(frames) == 3
    assert camera.get_status()["connected"] is True
    fix = locate(frames, MARKER)
    assert np.linalg.norm(fix.p_camera - [5.0, 5.0, 360.0]) < 0.5


def test_a_camera_that_cannot_start_says_what_to_check() -> None:
    def broken() -> Any:
        raise RuntimeError("xioctl(VIDIOC_S_FMT) failed")

    camera = RealSenseCamera(CameraConfig(), open_source=broken)
    with pytest.raises(CaptureError, match=r"cannot start the RealSense camera.*USB 3 cable"):
        camera.check()
    assert "VIDIOC_S_FMT" in str(camera.get_status()["last_error"])
