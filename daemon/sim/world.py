"""Ground truth of the simulated rig, built from a seed.

The needle pivots on its guide's bearing at a point outside the US image and slides in
and out, so its tip sweeps the image plane; each needle position has a true tip in image
pixels and, through the true transforms, in the camera frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from uscal.daemon.calibration.decompose import rotation_from_quaternion
from uscal.daemon.calibration.models import apply
from uscal.daemon.capture.frames import Intrinsics
from uscal.daemon.geometry import RigGeometry

Array = NDArray[np.float64]

# The seed's published T_probe_from_image and bracket offset (Zhao et al.).
SEED_T_PROBE_FROM_IMAGE = np.array(
    [[0.3418, 0.0074, -0.6193], [-0.0025, 0.3502, 28.2740], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
)
SEED_CAMERA_FROM_PROBE_MM = (35.31, -50.24, 349.0)

US_GRAB_SIZE = (320, 240)  # what the simulated grabber delivers (w, h)
US_CROP = (32, 0, 256, 240)  # the US image inside it: x, y, w, h
US_ORIGIN_PX = (128.0, 0.0)  # image (0, 0) in cropped pixels: u = 0 on the probe centre line
CAMERA_INTRINSICS = Intrinsics(640, 480, 615.0, 615.0, 320.5, 240.5)


@dataclass(frozen=True)
class NeedlePose:
    """One needle position: the tip in image px and the insertion direction (unit, image)."""

    tip_image: tuple[float, float]
    direction: tuple[float, float]


@dataclass
class SimWorld:
    seed: int
    geometry: RigGeometry
    T_probe_from_image: Array
    holes: tuple[int, int]
    pivot_image: tuple[float, float]
    poses: list[NeedlePose]
    floor_mm: float
    marker_radius_mm: float = 2.0
    needle: int = 0  # index of the pose the operator has set
    intrinsics: Intrinsics = CAMERA_INTRINSICS
    crop: tuple[int, int, int, int] = US_CROP
    origin_px: tuple[float, float] = US_ORIGIN_PX
    grab_size: tuple[int, int] = US_GRAB_SIZE

    @property
    def T_camera_from_probe(self) -> Array:
        return self.geometry.T_camera_from_probe(*self.holes)

    @property
    def T_camera_from_image(self) -> Array:
        return self.T_camera_from_probe @ self.T_probe_from_image

    @property
    def pose(self) -> NeedlePose:
        return self.poses[self.needle % len(self.poses)]

    def tip_camera(self, pose: NeedlePose | None = None) -> Array:
        p = pose or self.pose
        return np.asarray(apply(self.T_camera_from_image, np.array([p.tip_image]))[0], np.float64)

    def image_extent(self) -> tuple[float, float, float, float]:
        """u0, u1, v0, v1 of the US image in the image frame."""
        _, _, w, h = self.crop
        u0, v0 = -self.origin_px[0], -self.origin_px[1]
        return u0, u0 + w - 1, v0, v0 + h - 1

    def mapping_error_mm(self, T_camera_from_image: Array, step_px: float = 8.0) -> Array:
        """|T p - T_true p| over a grid covering the US image: the error a robot would see."""
        u0, u1, v0, v1 = self.image_extent()
        uu, vv = np.meshgrid(np.arange(u0, u1 + 1e-9, step_px), np.arange(v0, v1 + 1e-9, step_px))
        grid = np.column_stack([uu.ravel(), vv.ravel()])
        return np.asarray(
            np.linalg.norm(
                apply(T_camera_from_image, grid) - apply(self.T_camera_from_image, grid), axis=1
            )
        )


def _true_transform(rng: np.random.Generator) -> Array:
    """Near the seed's: pixel sizes within 1 %, a tilt of up to ~1.5 deg, origin within 1 mm."""
    su = 0.3418 * (1 + rng.uniform(-0.01, 0.01))
    sv = 0.3502 * (1 + rng.uniform(-0.01, 0.01))
    axis = rng.normal(size=3)
    angle = math.radians(rng.uniform(0.3, 1.5))
    q = np.append(np.sin(angle / 2) * axis / np.linalg.norm(axis), np.cos(angle / 2))
    R = rotation_from_quaternion(q)
    T = np.zeros((4, 3))
    T[:3, 0] = su * R[:, 0]
    T[:3, 1] = sv * R[:, 1]
    T[:3, 2] = SEED_T_PROBE_FROM_IMAGE[:3, 2] + rng.uniform(-1.0, 1.0, 3) * [1, 1, 0.5]
    T[3, 2] = 1.0
    return T


def _geometry(rng: np.random.Generator) -> RigGeometry:
    nominal = tuple(float(v) for v in np.array(SEED_CAMERA_FROM_PROBE_MM) + rng.uniform(-2, 2, 3))
    return RigGeometry(
        name="sim-rig",
        camera_holes_mm=tuple((20.0 * i, 0.0, 0.0) for i in range(5)),
        probe_holes_mm=tuple((0.0, 0.0, 15.0 * i) for i in range(5)),
        camera_from_probe_mm=(nominal[0], nominal[1], nominal[2]),
    )


def needle_poses(
    rng: np.random.Generator,
    pivot: tuple[float, float],
    extent: tuple[float, float, float, float],
    count: int,
) -> list[NeedlePose]:
    """Tips spread over the image (jittered grid), each on a line through the guide pivot."""
    u0, u1, v0, v1 = extent
    margin = 18.0
    cols = max(2, math.ceil(math.sqrt(count * 1.2)))
    rows = max(2, math.ceil(count / cols))
    cells = [(i, j) for j in range(rows) for i in range(cols)]
    rng.shuffle(cells)
    poses = []
    for i, j in (cells * (count // len(cells) + 1))[:count]:
        u = u0 + margin + (i + rng.uniform(0.15, 0.85)) * (u1 - u0 - 2 * margin) / cols
        v = v0 + margin + 10 + (j + rng.uniform(0.15, 0.85)) * (v1 - v0 - 2 * margin - 10) / rows
        d = np.array([u - pivot[0], v - pivot[1]])
        d /= np.linalg.norm(d)
        poses.append(NeedlePose((float(u), float(v)), (float(d[0]), float(d[1]))))
    return poses


def make_world(seed: int, points: int = 10) -> SimWorld:
    rng = np.random.default_rng(seed)
    geometry = _geometry(rng)
    T = _true_transform(rng)
    holes = (int(rng.integers(0, 3)), int(rng.integers(0, 3)))
    u0, u1, v0, v1 = -US_ORIGIN_PX[0], -US_ORIGIN_PX[0] + US_CROP[2] - 1, 0.0, US_CROP[3] - 1.0
    pivot = (u0 - 60.0 - rng.uniform(0, 20), v0 - 40.0 - rng.uniform(0, 20))
    poses = needle_poses(rng, pivot, (u0, u1, v0, v1), points)
    return SimWorld(
        seed=seed,
        geometry=geometry,
        T_probe_from_image=T,
        holes=holes,
        pivot_image=pivot,
        poses=poses,
        floor_mm=SEED_CAMERA_FROM_PROBE_MM[2] + 95.0,
    )
