"""Intel RealSense (D435i) backend: depth aligned to colour, filtered, in camera millimetres.

`RealSenseCamera` opens the camera by serial number through `rs.pipeline` with depth (z16)
and colour (bgr8) streams and the configured visual preset; each capture drops a few frames
(exposure and queue), then takes N framesets, aligns depth to colour with `rs.align`, runs
the depth filters (depth to disparity, spatial, temporal, back to depth, optional hole
filling) and hands frames whose deprojection is librealsense's own
`rs2_deproject_pixel_to_point` with the colour stream's intrinsics (lens model included).

A camera that stops delivering frames (unplugged, USB reset) raises CaptureError; the next
grab, or `check()`, reopens it, so the daemon recovers when it comes back.

What the tests exercise without a camera: `FramesetProcessor` and `RealSenseCamera.grab` on
framesets from an `rs.software_device` through a real `rs.syncer` (align, filters and
deprojection are librealsense's code), frame loss and recovery. Not exercised: device
selection and `rs.pipeline` start (`_open_pipeline`), and the preset on a real sensor.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from uscal.daemon.capture.frames import CaptureError, DepthColourFrame, Intrinsics, lost_device
from uscal.daemon.config import CameraConfig

log = logging.getLogger("uscal.camera")


def import_rs() -> Any:
    try:
        import pyrealsense2 as rs
    except ImportError as exc:
        raise CaptureError(
            f"pyrealsense2 cannot be imported ({exc}): install it with pip, and on Debian "
            "`apt-get install libusb-1.0-0`"
        ) from exc
    return rs


class FrameSource(Protocol):
    """What `rs.pipeline` and `rs.syncer` both offer."""

    def wait_for_frames(self, timeout_ms: int) -> Any: ...


class FramesetProcessor:
    """Align, filter and convert RealSense framesets into DepthColourFrames."""

    def __init__(self, cfg: CameraConfig) -> None:
        self.rs = import_rs()
        self.cfg = cfg
        self.align = self.rs.align(self.rs.stream.color)

    def filters(self) -> list[Any]:
        """A fresh filter chain (the temporal filter must not carry history across captures)."""
        rs, cfg = self.rs, self.cfg
        chain: list[Any] = []
        if cfg.spatial_filter or cfg.temporal_filter:
            chain.append(rs.disparity_transform(True))
            if cfg.spatial_filter:
                chain.append(rs.spatial_filter())
            if cfg.temporal_filter:
                chain.append(rs.temporal_filter())
            chain.append(rs.disparity_transform(False))
        if cfg.hole_filling:
            chain.append(rs.hole_filling_filter())
        return chain

    def process(self, frameset: Any, chain: list[Any]) -> DepthColourFrame | None:
        """One DepthColourFrame, or None for a frameset without both streams."""
        aligned = self.align.process(frameset)
        depth = aligned.get_depth_frame()
        colour = aligned.get_color_frame()
        if not depth or not colour:
            return None
        for block in chain:
            depth = block.process(depth)
        depth = depth.as_depth_frame()
        intr = colour.get_profile().as_video_stream_profile().get_intrinsics()
        depth_array = np.asanyarray(depth.get_data()).copy()
        colour_array = np.asanyarray(colour.get_data()).copy()
        if colour_array.ndim != 3 or depth_array.shape != colour_array.shape[:2]:
            raise CaptureError(
                f"unexpected RealSense frames: colour {colour_array.shape}, depth "
                f"{depth_array.shape}; configure bgr8 colour and z16 depth"
            )
        rs = self.rs

        def deproject(x: float, y: float, z_mm: float) -> NDArray[np.float64]:
            return np.array(rs.rs2_deproject_pixel_to_point(intr, [x, y], z_mm), np.float64)

        return DepthColourFrame(
            colour=colour_array,
            depth=depth_array,
            depth_scale_mm=float(depth.get_units()) * 1000.0,
            intrinsics=Intrinsics(intr.width, intr.height, intr.fx, intr.fy, intr.ppx, intr.ppy),
            timestamp=colour.get_timestamp() / 1000.0,
            deprojector=deproject,
        )


class RealSenseCamera:
    """The depth camera; `open_source` is replaced in tests by a software-device syncer."""

    def __init__(
        self, cfg: CameraConfig, open_source: Callable[[], FrameSource] | None = None
    ) -> None:
        self.cfg = cfg
        self.processor = FramesetProcessor(cfg)
        self._open_source = open_source or self._open_pipeline
        self._source: FrameSource | None = None
        self._lock = threading.Lock()
        self.frames_captured = 0
        self.last_error = ""
        self.device_name = ""

    # -- public ---------------------------------------------------------------------------
    def get_status(self) -> dict[str, object]:
        return {
            "backend": "realsense",
            "serial": self.cfg.serial or "(first found)",
            "device": self.device_name,
            "connected": self._source is not None and not self.last_error,
            "frames": self.frames_captured,
            "last_error": self.last_error,
        }

    def check(self) -> None:
        """Open the camera if it is closed; CaptureError says why it cannot be."""
        with self._lock:
            self._ensure_open()

    def grab(self, count: int) -> list[DepthColourFrame]:
        with self._lock:
            source = self._ensure_open()
            chain = self.processor.filters()
            timeout_ms = int(self.cfg.timeout_s * 1000)
            frames: list[DepthColourFrame] = []
            dropped = 0
            try:
                while len(frames) < count:
                    frameset = source.wait_for_frames(timeout_ms)
                    frame = self.processor.process(frameset, chain)
                    if frame is None:
                        continue  # a frameset that lacks one stream (the first often does)
                    if dropped < self.cfg.discard_frames:
                        dropped += 1
                        continue
                    frames.append(frame)
            except RuntimeError as exc:
                self._lost(
                    f"no frames from the RealSense camera for {self.cfg.timeout_s} s ({exc})"
                )
            self.frames_captured += len(frames)
            self.last_error = ""
            return frames

    def close(self) -> None:
        with self._lock:
            self._close()

    # -- internals ------------------------------------------------------------------------
    def _ensure_open(self) -> FrameSource:
        if self._source is None:
            try:
                self._source = self._open_source()
            except CaptureError as exc:
                self.last_error = str(exc)
                raise
            except RuntimeError as exc:
                self.last_error = f"cannot start the RealSense camera: {exc}"
                raise CaptureError(f"{self.last_error}: check its USB 3 cable") from exc
            log.info("RealSense camera open %s", self.device_name)
        return self._source

    def _lost(self, reason: str) -> None:
        error = lost_device(log, reason)
        self.last_error = str(error)
        self._close()
        raise error

    def _close(self) -> None:
        source, self._source = self._source, None
        stop = getattr(source, "stop", None)
        if stop is not None:
            try:
                stop()
            except RuntimeError as exc:
                log.debug("stopping the RealSense pipeline: %s", exc)

    def _open_pipeline(self) -> FrameSource:
        rs = self.processor.rs
        cfg = self.cfg
        devices = list(rs.context().query_devices())
        serials = [d.get_info(rs.camera_info.serial_number) for d in devices]
        if not devices:
            raise CaptureError("no RealSense camera found: check its USB 3 cable and power")
        if cfg.serial and cfg.serial not in serials:
            raise CaptureError(
                f"RealSense {cfg.serial} not found (connected: {', '.join(serials)}): "
                "set [camera] serial"
            )
        if not cfg.serial and len(devices) > 1:
            raise CaptureError(
                f"{len(devices)} RealSense cameras ({', '.join(serials)}): set [camera] serial"
            )
        serial = cfg.serial or serials[0]
        pipeline = rs.pipeline()
        config = rs.config()
        config.enable_device(serial)
        config.enable_stream(rs.stream.depth, cfg.width, cfg.height, rs.format.z16, cfg.fps)
        config.enable_stream(rs.stream.color, cfg.width, cfg.height, rs.format.bgr8, cfg.fps)
        profile = pipeline.start(config)
        device = profile.get_device()
        self.device_name = f"{device.get_info(rs.camera_info.name)} {serial}"
        depth_sensor = device.first_depth_sensor()
        if depth_sensor.supports(rs.option.visual_preset):
            preset = getattr(rs.rs400_visual_preset, cfg.preset)  # a name checked by config
            depth_sensor.set_option(rs.option.visual_preset, int(preset))
        return pipeline  # type: ignore[no-any-return]
