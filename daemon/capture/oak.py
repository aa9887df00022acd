"""Luxonis OAK backend (depthai v3): stereo depth aligned to the colour camera.

The device graph: colour camera CAM_A (BGR, the configured size), the two mono cameras
CAM_B/CAM_C into StereoDepth with the ACCURACY preset, depth aligned to CAM_A at the colour
size, both into a Sync node whose groups the host reads. Intrinsics come from the device's
own calibration (`readCalibration().getCameraIntrinsics(CAM_A, w, h)`); depth is in mm.

What runs without a device (and is tested): `intrinsics_from_calibration` on a real
`dai.CalibrationHandler`, `frame_from_arrays`, the Sync node (a host-capable node), and the
no-device error path of `dai.Device`. Not exercised here: `build_graph`'s device nodes
(Camera and StereoDepth cannot be created in a host-only pipeline), streaming, and the
unplug/replug path on a real OAK.
"""

from __future__ import annotations

import datetime
import logging
import os
import threading
import time
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uscal.daemon.capture.frames import CaptureError, DepthColourFrame, Intrinsics, lost_device
from uscal.daemon.config import CameraConfig

log = logging.getLogger("uscal.camera")


def import_dai() -> Any:
    os.environ.setdefault("DEPTHAI_SEARCH_TIMEOUT", "3000")  # ms, instead of ~11 s
    try:
        import depthai as dai
    except ImportError as exc:
        raise CaptureError(f"depthai cannot be imported ({exc}): pip install depthai") from exc
    return dai


def intrinsics_from_calibration(calibration: Any, dai: Any, width: int, height: int) -> Intrinsics:
    """Colour-camera intrinsics at the stream size, from the device's calibration."""
    K = calibration.getCameraIntrinsics(dai.CameraBoardSocket.CAM_A, width, height)
    return Intrinsics(width, height, K[0][0], K[1][1], K[0][2], K[1][2])


def frame_from_arrays(
    bgr: NDArray[np.uint8], depth_mm: NDArray[np.uint16], intrinsics: Intrinsics, t: float
) -> DepthColourFrame:
    if bgr.shape[:2] != depth_mm.shape or bgr.shape[:2] != (intrinsics.height, intrinsics.width):
        raise CaptureError(
            f"OAK frames do not match: colour {bgr.shape[:2]}, depth {depth_mm.shape}, "
            f"intrinsics {intrinsics.height}x{intrinsics.width}"
        )
    return DepthColourFrame(bgr, depth_mm, 1.0, intrinsics, t)


def build_graph(dai: Any, pipeline: Any, cfg: CameraConfig) -> Any:
    """Colour + stereo depth aligned to it, synchronised; returns the host output queue."""
    size = (cfg.width, cfg.height)
    colour = pipeline.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_A)
    left = pipeline.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_B)
    right = pipeline.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_C)
    stereo = pipeline.create(dai.node.StereoDepth)
    stereo.setDefaultProfilePreset(dai.node.StereoDepth.PresetMode.ACCURACY)
    stereo.setDepthAlign(dai.CameraBoardSocket.CAM_A)
    stereo.setOutputSize(*size)
    left.requestOutput((640, 400)).link(stereo.left)
    right.requestOutput((640, 400)).link(stereo.right)
    sync = pipeline.create(dai.node.Sync)
    sync.setSyncThreshold(datetime.timedelta(milliseconds=20))
    colour.requestOutput(size, dai.ImgFrame.Type.BGR888i, fps=float(cfg.fps)).link(
        sync.inputs["rgb"]
    )
    stereo.depth.link(sync.inputs["depth"])
    return sync.out.createOutputQueue(maxSize=4, blocking=False)


class OakCamera:
    """The OAK depth camera, opened by device id (`[camera] serial`) or the first found."""

    def __init__(self, cfg: CameraConfig) -> None:
        self.cfg = cfg
        self.dai = import_dai()
        self._lock = threading.Lock()
        self._pipeline: Any = None
        self._queue: Any = None
        self._intrinsics: Intrinsics | None = None
        self.frames_captured = 0
        self.last_error = ""

    def get_status(self) -> dict[str, object]:
        return {
            "backend": "oak",
            "serial": self.cfg.serial or "(first found)",
            "connected": self._pipeline is not None and not self.last_error,
            "frames": self.frames_captured,
            "last_error": self.last_error,
        }

    def check(self) -> None:
        with self._lock:
            self._ensure_open()

    def grab(self, count: int) -> list[DepthColourFrame]:
        with self._lock:
            queue = self._ensure_open()
            assert self._intrinsics is not None
            frames: list[DepthColourFrame] = []
            skipped = 0
            deadline = time.monotonic() + self.cfg.timeout_s
            while len(frames) < count:
                try:
                    group = queue.tryGet()
                except RuntimeError as exc:
                    self._lost(f"the OAK camera stopped ({exc})")
                if group is None:
                    if time.monotonic() > deadline:
                        self._lost(f"no frames from the OAK camera for {self.cfg.timeout_s} s")
                    time.sleep(0.005)
                    continue
                deadline = time.monotonic() + self.cfg.timeout_s
                if skipped < self.cfg.discard_frames:
                    skipped += 1
                    continue
                rgb, depth = group["rgb"], group["depth"]
                frames.append(
                    frame_from_arrays(
                        rgb.getCvFrame(), depth.getFrame(), self._intrinsics, time.time()
                    )
                )
            self.frames_captured += len(frames)
            self.last_error = ""
            return frames

    def _ensure_open(self) -> Any:
        if self._queue is not None:
            return self._queue
        dai, cfg = self.dai, self.cfg
        try:
            device = dai.Device(dai.DeviceInfo(cfg.serial)) if cfg.serial else dai.Device()
        except RuntimeError as exc:
            which = f"OAK {cfg.serial}" if cfg.serial else "an OAK camera"
            self.last_error = f"cannot open {which} ({exc}): check its USB cable and power"
            raise CaptureError(self.last_error) from exc
        pipeline = dai.Pipeline(device)
        queue = build_graph(dai, pipeline, cfg)
        self._intrinsics = intrinsics_from_calibration(
            device.readCalibration(), dai, cfg.width, cfg.height
        )
        pipeline.start()
        self._pipeline, self._queue = pipeline, queue
        log.info("OAK camera %s open", device.getDeviceId())
        return queue

    def _lost(self, reason: str) -> None:
        error = lost_device(log, reason)
        self.last_error = str(error)
        pipeline, self._pipeline, self._queue = self._pipeline, None, None
        if pipeline is not None:
            try:
                pipeline.stop()
                pipeline.wait()
            except RuntimeError as exc:
                log.debug("stopping the OAK pipeline: %s", exc)
        raise error
