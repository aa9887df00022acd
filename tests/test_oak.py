"""The OAK backend as far as depthai runs without a device (see daemon/capture/oak.py)."""

from __future__ import annotations

import numpy as np
import pytest

from uscal.daemon.capture.frames import CaptureError, Intrinsics
from uscal.daemon.capture.oak import OakCamera, frame_from_arrays, intrinsics_from_calibration
from uscal.daemon.config import CameraConfig

dai = pytest.importorskip("depthai")


def test_intrinsics_come_from_the_device_calibration_scaled_to_the_stream() -> None:
    calibration = dai.CalibrationHandler()
    K = [[1500.0, 0.0, 960.0], [0.0, 1500.0, 540.0], [0.0, 0.0, 1.0]]
    calibration.setCameraIntrinsics(dai.CameraBoardSocket.CAM_A, K, 1920, 1080)
    intr = intrinsics_from_calibration(calibration, dai, 640, 360)
    assert intr.width == 640 and intr.height == 360
    assert intr.fx == pytest.approx(500.0) and intr.fy == pytest.approx(500.0)
    assert (intr.ppx, intr.ppy) == (pytest.approx(320.0), pytest.approx(180.0))


def test_frames_of_different_sizes_are_refused() -> None:
    intr = Intrinsics(640, 400, 500.0, 500.0, 320.0, 200.0)
    bgr = np.zeros((400, 640, 3), np.uint8)
    frame = frame_from_arrays(bgr, np.full((400, 640), 350, np.uint16), intr, 0.0)
    assert frame.depth_scale_mm == 1.0
    np.testing.assert_allclose(frame.deproject(320.0, 200.0, 350.0), [0.0, 0.0, 350.0])
    with pytest.raises(CaptureError, match="OAK frames do not match"):
        frame_from_arrays(bgr, np.zeros((200, 320), np.uint16), intr, 0.0)


def test_no_oak_connected_is_a_clear_capture_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("DEPTHAI_SEARCH_TIMEOUT", "300")
    camera = OakCamera(CameraConfig(backend="oak", serial="14442C10D13EABCE00"))
    with pytest.raises(CaptureError, match=r"cannot open OAK 14442C10D13EABCE00 .*USB cable"):
        camera.check()
    assert camera.get_status()["connected"] is False
