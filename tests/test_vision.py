"""Marker localisation and the classical needle detector on the simulated devices."""

from __future__ import annotations

import numpy as np
import pytest

from uscal.daemon.capture.frames import DepthColourFrame
from uscal.daemon.config import MarkerConfig
from uscal.daemon.sim.camera import MARKER_BGR, SimCamera
from uscal.daemon.sim.ultrasound import SimUltrasound
from uscal.daemon.sim.world import make_world
from uscal.daemon.vision.marker import MarkerError, locate
from uscal.models.needle.classical import find_tip
from uscal.models.needle.tip import tip_from_mask


@pytest.fixture(scope="module")
def world():  # type: ignore[no-untyped-def]
    return make_world(11, points=40)


def test_marker_error_against_ground_truth(world) -> None:  # type: ignore[no-untyped-def]
    cam = SimCamera(world, seed=2)
    cfg = MarkerConfig(radius_mm=world.marker_radius_mm)
    errors = []
    for i in range(40):
        world.needle = i
        errors.append(locate(cam.grab(3), cfg).p_camera - world.tip_camera())
    e = np.array(errors)
    assert np.median(np.hypot(e[:, 0], e[:, 1])) <= 0.3
    assert np.median(np.abs(e[:, 2])) <= 0.7


def test_no_marker_is_refused(world) -> None:  # type: ignore[no-untyped-def]
    cam = SimCamera(world, seed=2)
    cam.visible = False
    with pytest.raises(MarkerError, match="no marker found") as info:
        locate(cam.grab(1), MarkerConfig())
    assert info.value.code == "no_marker"


def test_two_markers_are_refused(world) -> None:  # type: ignore[no-untyped-def]
    frame = SimCamera(world, seed=2).render()
    colour = frame.colour.copy()
    colour[20:30, 20:30] = MARKER_BGR.astype(np.uint8)
    twin = DepthColourFrame(
        colour, frame.depth, frame.depth_scale_mm, frame.intrinsics, frame.timestamp
    )
    with pytest.raises(MarkerError, match="2 marker-coloured blobs"):
        locate([twin], MarkerConfig(radius_mm=world.marker_radius_mm))


def test_no_depth_on_marker_is_refused(world) -> None:  # type: ignore[no-untyped-def]
    frame = SimCamera(world, seed=2).render()
    holes = DepthColourFrame(frame.colour, np.zeros_like(frame.depth), 1.0, frame.intrinsics, 0.0)
    with pytest.raises(MarkerError, match="valid depth pixels"):
        locate([holes], MarkerConfig(radius_mm=world.marker_radius_mm))


def test_classical_tip_against_ground_truth(world) -> None:  # type: ignore[no-untyped-def]
    us = SimUltrasound(world, seed=3)
    x, y, w, h = world.crop
    errors = []
    for i in range(30):
        world.needle = i
        result = find_tip(us.render()[y : y + h, x : x + w], "left")
        assert result.found, result.reason
        truth = np.array(world.pose.tip_image) + np.array(world.origin_px)
        errors.append(np.linalg.norm(np.array(result.tip) - truth))
        assert np.dot(result.direction, world.pose.direction) > 0.99
    assert np.median(errors) <= 1.0
    assert np.percentile(errors, 95) <= 2.0


def test_no_needle_without_water(world) -> None:  # type: ignore[no-untyped-def]
    from uscal.firmware_bridge.sim.physics import Sink

    us = SimUltrasound(world, Sink(1.0, level=0.0), seed=3)
    x, y, w, h = world.crop
    result = find_tip(us.render()[y : y + h, x : x + w], "auto")
    assert not result.found and "sink" in result.reason


def _line_mask(p0: tuple[int, int], p1: tuple[int, int]) -> np.ndarray:
    import cv2

    mask = np.zeros((100, 160), np.uint8)
    cv2.line(mask, p0, p1, 1, 3)
    return mask


@pytest.mark.parametrize(("insertion", "tip_x"), [("left", 120), ("right", 10)])
def test_tip_is_the_end_that_entered_first(insertion: str, tip_x: int) -> None:
    mask = _line_mask((10, 20), (120, 70))
    result = tip_from_mask(mask.astype(float) * 200, mask, insertion)
    assert result.found and result.tip is not None
    assert abs(result.tip[0] - tip_x) < 4


def test_auto_insertion_takes_the_end_at_the_border_as_entry() -> None:
    mask = _line_mask((0, 20), (100, 70))
    result = tip_from_mask(mask.astype(float) * 200, mask, "auto")
    assert result.tip is not None and abs(result.tip[0] - 100) < 4


def test_two_needles_and_empty_masks_are_refused() -> None:
    mask = _line_mask((0, 10), (100, 30)) | _line_mask((0, 60), (100, 90))
    assert "two needle-like echoes" in tip_from_mask(mask * 200.0, mask, "left").reason
    empty = np.zeros((50, 50), np.uint8)
    assert not tip_from_mask(empty * 1.0, empty, "left").found


def test_bench_marker_writes_error_and_timing(tmp_path) -> None:  # type: ignore[no-untyped-def]
    import json

    from uscal.daemon.bench import bench_marker

    line = bench_marker(tmp_path, positions=6, frames=2)
    figures = json.loads((tmp_path / "marker.json").read_text())
    assert figures["positions"] == 6 and figures["refused"] == 0
    assert 0 < figures["lateral_mm"]["median"] <= figures["lateral_mm"]["p95"] < 1.0
    assert figures["locate_ms_per_capture"]["median"] > 0
    assert "marker over 6 positions" in line


def test_marker_outside_the_working_range_is_refused(world) -> None:  # type: ignore[no-untyped-def]
    frames = SimCamera(world, seed=2).grab(2)
    cfg = MarkerConfig(radius_mm=world.marker_radius_mm, min_range_mm=150.0, max_range_mm=300.0)
    with pytest.raises(MarkerError, match="outside the working range 150-300 mm") as info:
        locate(frames, cfg)
    assert info.value.code == "out_of_range"


def test_a_marker_moving_between_frames_is_refused(world) -> None:  # type: ignore[no-untyped-def]
    cam = SimCamera(world, seed=2)
    world.needle = 0
    first = cam.render()
    world.needle = 1  # the needle moved between the frames of one capture
    second = cam.render()
    with pytest.raises(MarkerError, match=r"moved .* px between frames: hold the needle") as info:
        locate([first, second], MarkerConfig(radius_mm=world.marker_radius_mm))
    assert info.value.code == "moving"
