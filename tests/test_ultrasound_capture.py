"""The UVC grabber path through OpenCV, on real video files written by the test."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from uscal.daemon.capture.frames import CaptureError
from uscal.daemon.capture.ultrasound import UvcGrabber, check_feed, crop_average
from uscal.daemon.config import UltrasoundConfig
from uscal.daemon.sim.ultrasound import SimUltrasound
from uscal.daemon.sim.world import make_world
from uscal.models.needle.classical import find_tip


def _write_video(path: Path, frames: list[np.ndarray]) -> None:
    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30, (w, h))
    assert writer.isOpened()
    for frame in frames:
        writer.write(cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR))  # grabbers deliver colour
    writer.release()


def _config(path: Path, world) -> UltrasoundConfig:  # type: ignore[no-untyped-def]
    w, h = world.grab_size
    return UltrasoundConfig(
        backend="uvc", device=str(path), width=w, height=h, crop=list(world.crop)
    )


@pytest.fixture(scope="module")
def world():  # type: ignore[no-untyped-def]
    return make_world(21, points=5)


def test_video_file_frames_come_back_grey_cropped_and_the_tip_is_found(
    tmp_path: Path,
    world,  # type: ignore[no-untyped-def]
) -> None:
    world.needle = 2
    rendered = SimUltrasound(world, seed=4).grab(6)
    _write_video(tmp_path / "us.avi", rendered)
    grabber = UvcGrabber(_config(tmp_path / "us.avi", world))
    frames = grabber.grab(3)
    assert len(frames) == 3 and frames[0].shape == rendered[0].shape and frames[0].ndim == 2
    assert float(np.mean(cv2.absdiff(frames[0], rendered[0]))) < 3.0  # MJPEG is lossy
    check_feed(frames)
    image = crop_average(frames, list(world.crop))
    assert image.shape == (world.crop[3], world.crop[2])
    tip = find_tip(image, "left")
    truth = np.array(world.pose.tip_image) + np.array(world.origin_px)
    assert tip.found and tip.tip is not None
    assert np.linalg.norm(np.array(tip.tip) - truth) < 1.5
    assert grabber.get_status()["frames"] == 3


def test_a_frozen_feed_is_refused(tmp_path: Path, world) -> None:  # type: ignore[no-untyped-def]
    still = SimUltrasound(world, seed=4).render()
    _write_video(tmp_path / "frozen.avi", [still] * 4)
    frames = UvcGrabber(_config(tmp_path / "frozen.avi", world)).grab(3)
    with pytest.raises(CaptureError, match=r"frozen.*unfreeze the US machine"):
        check_feed(frames)


def test_a_black_feed_is_refused(tmp_path: Path, world) -> None:  # type: ignore[no-untyped-def]
    w, h = world.grab_size
    _write_video(tmp_path / "black.avi", [np.zeros((h, w), np.uint8)] * 4)
    frames = UvcGrabber(_config(tmp_path / "black.avi", world)).grab(3)
    with pytest.raises(CaptureError, match="black: switch the US machine on"):
        check_feed(frames)


def test_the_end_of_the_feed_is_a_lost_grabber_and_it_reopens(
    tmp_path: Path,
    world,  # type: ignore[no-untyped-def]
) -> None:
    _write_video(tmp_path / "short.avi", SimUltrasound(world, seed=4).grab(2))
    grabber = UvcGrabber(_config(tmp_path / "short.avi", world))
    with pytest.raises(CaptureError, match=r"stopped delivering frames.*unplugged"):
        grabber.grab(3)
    assert grabber.get_status()["connected"] is False
    assert len(grabber.grab(2)) == 2  # reopened from the start


def test_missing_device_and_wrong_size_say_what_to_fix(
    tmp_path: Path,
    world,  # type: ignore[no-untyped-def]
) -> None:
    with pytest.raises(CaptureError, match=r"cannot open the US grabber .*plugged in"):
        UvcGrabber(UltrasoundConfig(device=str(tmp_path / "none.avi"))).check()
    _write_video(tmp_path / "us.avi", SimUltrasound(world, seed=4).grab(2))
    cfg = UltrasoundConfig(device=str(tmp_path / "us.avi"), width=640, height=480)
    with pytest.raises(CaptureError, match="gives 320x240, the config asks for 640x480"):
        UvcGrabber(cfg).check()


def test_a_crop_outside_the_frame_is_refused() -> None:
    with pytest.raises(CaptureError, match=r"crop .* does not fit the 320x240 frames"):
        crop_average([np.zeros((240, 320), np.uint8)], [100, 0, 256, 240])
