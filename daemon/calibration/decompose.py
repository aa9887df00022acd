"""What a 4x3 T_probe_from_image means physically, and its factorisation for a tf tree.

`T_probe_from_image` = [R | t] applied to [s_u u, s_v v, 0]: a rigid placement of the image
plane in the probe frame plus the pixel spacing. For the similarity and anisotropic models
the factorisation is exact; for the affine model R is the nearest rotation to the scaled
axes (polar decomposition) and the remaining skew is reported.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


@dataclass(frozen=True)
class ImagePlane:
    mm_per_px: tuple[float, float]
    axis_angle_deg: float
    normal_probe: tuple[float, float, float]
    R_probe_from_plane: Array  # 3x3 rotation: plane x, y, normal as columns
    t_probe_mm: tuple[float, float, float]
    skew_deg: float

    def tf(self) -> dict[str, object]:
        """The rigid part as a ROS tf holds it (metres, quaternion x, y, z, w)."""
        return {
            "translation_m": [v / 1000.0 for v in self.t_probe_mm],
            "quaternion_xyzw": list(quaternion_xyzw(self.R_probe_from_plane)),
            "pixel_spacing_m": [v / 1000.0 for v in self.mm_per_px],
        }


def quaternion_xyzw(R: Array) -> tuple[float, float, float, float]:
    """Unit quaternion of a rotation matrix (Shepperd's method), w >= 0."""
    m = R
    trace = float(m[0, 0] + m[1, 1] + m[2, 2])
    if trace > 0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = s / 4, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = (m[0, 1] + m[1, 0]) / s, s / 4, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, s / 4, (m[1, 0] - m[0, 1]) / s
    qa = np.array(q, dtype=float)
    qa /= np.linalg.norm(qa)
    if qa[3] < 0:
        qa = -qa
    return float(qa[0]), float(qa[1]), float(qa[2]), float(qa[3])


def rotation_from_quaternion(q_xyzw: Array) -> Array:
    x, y, z, w = np.asarray(q_xyzw, dtype=float) / np.linalg.norm(q_xyzw)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def image_plane(T_probe_from_image: Array) -> ImagePlane:
    c0, c1, t = T_probe_from_image[:3, 0], T_probe_from_image[:3, 1], T_probe_from_image[:3, 2]
    su, sv = float(np.linalg.norm(c0)), float(np.linalg.norm(c1))
    cos_angle = float(np.clip(c0 @ c1 / (su * sv), -1.0, 1.0))
    angle = float(np.degrees(np.arccos(cos_angle)))
    U, _, Vt = np.linalg.svd(np.column_stack([c0 / su, c1 / sv]), full_matrices=False)
    axes = U @ Vt
    normal = np.cross(axes[:, 0], axes[:, 1])
    R = np.column_stack([axes[:, 0], axes[:, 1], normal])
    return ImagePlane(
        mm_per_px=(su, sv),
        axis_angle_deg=angle,
        normal_probe=(float(normal[0]), float(normal[1]), float(normal[2])),
        R_probe_from_plane=R,
        t_probe_mm=(float(t[0]), float(t[1]), float(t[2])),
        skew_deg=90.0 - angle,
    )
