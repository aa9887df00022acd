"""US frames: the UVC frame grabber through OpenCV, the feed checks, crop and averaging.

`UvcGrabber` opens the grabber by device path (V4L2), index, or a video file or stream URL
(OpenCV's FFMPEG backend: recordings for field training and the tests), asks for the
configured size and rate, drops the frames the driver has queued, and returns grey frames.
A grabber that stops delivering raises CaptureError and is reopened on the next grab.
`check_feed` refuses a black feed (US machine off, cable loose) and a frozen one (the US
machine's freeze button, a stuck grabber), which would otherwise give a stale tip.
"""

from __future__ import annotations

import itertools
import logging
import threading

import cv2
import numpy as np
from numpy.typing import NDArray

from uscal.daemon.capture.frames import CaptureError, lost_device
from uscal.daemon.config import UltrasoundConfig

log = logging.getLogger("uscal.ultrasound")
# OpenCV prints a WARN line on stderr for every failed open; our own message says more, once.
cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)

BLACK_MEAN = 3.0  # grey levels: a live B-mode image always has brighter speckle and text
BLACK_P99 = 12.0
FROZEN_MEAN_DIFF = 0.05  # mean |difference| between consecutive frames of a live feed is > 0.5
DISCARD_FRAMES = 2  # frames the V4L2 queue holds from before the request


def check_feed(frames: list[NDArray[np.uint8]]) -> None:
    """CaptureError when the frames are black or do not change (two or more frames)."""
    if all(float(f.mean()) < BLACK_MEAN and np.percentile(f, 99) < BLACK_P99 for f in frames):
        raise CaptureError(
            "the US image is black: switch the US machine on, check its video output and the "
            "grabber's cable"
        )
    if len(frames) >= 2:
        diffs = [float(np.mean(cv2.absdiff(a, b))) for a, b in itertools.pairwise(frames)]
        if max(diffs) < FROZEN_MEAN_DIFF:
            raise CaptureError(
                "the US image is frozen (identical frames): unfreeze the US machine, or replug "
                "the grabber"
            )


def crop_average(frames: list[NDArray[np.uint8]], crop: list[int]) -> NDArray[np.uint8]:
    """Average grabbed frames and cut out the configured image region (x, y, w, h)."""
    stack = np.mean([f.astype(np.float32) for f in frames], axis=0)
    x, y, w, h = crop
    if w > 0 and h > 0:
        if y + h > stack.shape[0] or x + w > stack.shape[1]:
            raise CaptureError(
                f"[ultrasound] crop {crop} does not fit the {stack.shape[1]}x{stack.shape[0]} "
                "frames: fix the crop or the grabber's resolution"
            )
        stack = stack[y : y + h, x : x + w]
    return np.asarray(np.clip(np.rint(stack), 0, 255), dtype=np.uint8)


def _grey(frame: NDArray[np.uint8] | cv2.typing.MatLike) -> NDArray[np.uint8]:
    if frame.ndim == 3:
        frame = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    return np.asarray(frame, np.uint8)


class UvcGrabber:
    """A UVC (or file) video source giving grey frames of the configured size."""

    def __init__(self, cfg: UltrasoundConfig) -> None:
        self.cfg = cfg
        self._capture: cv2.VideoCapture | None = None
        self._lock = threading.Lock()
        self.frames_captured = 0
        self.last_error = ""

    def get_status(self) -> dict[str, object]:
        return {
            "backend": "uvc",
            "device": self.cfg.device,
            "connected": self._capture is not None and not self.last_error,
            "frames": self.frames_captured,
            "last_error": self.last_error,
        }

    def check(self) -> None:
        with self._lock:
            self._ensure_open()

    def grab(self, count: int) -> list[NDArray[np.uint8]]:
        with self._lock:
            capture = self._ensure_open()
            frames = []
            skip = DISCARD_FRAMES if self._is_device() else 0
            for i in range(skip + count):
                ok, frame = capture.read()
                if not ok or frame is None:
                    self._lost(f"the US grabber {self.cfg.device} stopped delivering frames")
                if i >= skip:
                    frames.append(_grey(frame))
            self.frames_captured += len(frames)
            self.last_error = ""
            return frames

    def close(self) -> None:
        with self._lock:
            capture, self._capture = self._capture, None
            if capture is not None:
                capture.release()

    def _is_device(self) -> bool:
        return self.cfg.device.isdigit() or self.cfg.device.startswith("/dev/")

    def _ensure_open(self) -> cv2.VideoCapture:
        if self._capture is not None:
            return self._capture
        cfg = self.cfg
        if self._is_device():
            source: int | str = int(cfg.device) if cfg.device.isdigit() else cfg.device
            capture = cv2.VideoCapture(source, cv2.CAP_V4L2)
        else:
            capture = cv2.VideoCapture(cfg.device)
        if not capture.isOpened():
            self.last_error = (
                f"cannot open the US grabber {cfg.device}: check that it is plugged in and "
                "that [ultrasound] device names it (a udev name like /dev/uscal-grabber is best)"
            )
            raise CaptureError(self.last_error)
        if self._is_device():
            capture.set(cv2.CAP_PROP_FRAME_WIDTH, cfg.width)
            capture.set(cv2.CAP_PROP_FRAME_HEIGHT, cfg.height)
            capture.set(cv2.CAP_PROP_FPS, cfg.fps)
        size = (
            int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)),
            int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT)),
        )
        if size != (cfg.width, cfg.height):
            capture.release()
            self.last_error = (
                f"the US grabber {cfg.device} gives {size[0]}x{size[1]}, the config asks for "
                f"{cfg.width}x{cfg.height}: set [ultrasound] width/height to what it supports"
            )
            raise CaptureError(self.last_error)
        log.info("US grabber %s open at %dx%d", cfg.device, *size)
        self._capture = capture
        return capture

    def _lost(self, reason: str) -> None:
        error = lost_device(log, reason)
        self.last_error = str(error)
        capture, self._capture = self._capture, None
        if capture is not None:
            capture.release()
        raise error
