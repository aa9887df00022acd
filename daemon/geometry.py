"""Rig geometry: the bracket hole grids, and T_camera_from_probe from the holes in use.

A versioned TOML file (schema `uscal.rig-geometry/1`) gives each bracket's hole offsets in
the base-plate frame (axes parallel to the camera's, as the seed's rig is built) and the
nominal T_camera_from_probe with both brackets in hole 0. The transform is a pure
translation, as in the seed method.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

SCHEMA = "uscal.rig-geometry/1"


class GeometryError(ValueError):
    """A rig geometry file or a hole index that cannot be used."""


@dataclass(frozen=True)
class RigGeometry:
    name: str
    camera_holes_mm: tuple[tuple[float, float, float], ...]
    probe_holes_mm: tuple[tuple[float, float, float], ...]
    camera_from_probe_mm: tuple[float, float, float]

    def T_camera_from_probe(self, camera_hole: int, probe_hole: int) -> NDArray[np.float64]:
        for which, hole, holes in (
            ("camera", camera_hole, self.camera_holes_mm),
            ("probe", probe_hole, self.probe_holes_mm),
        ):
            if not 0 <= hole < len(holes):
                raise GeometryError(
                    f"{which} bracket reports hole {hole}, but the rig geometry "
                    f"{self.name!r} has holes 0..{len(holes) - 1}: seat the bracket in a hole"
                )
        T = np.eye(4)
        T[:3, 3] = (
            np.array(self.camera_from_probe_mm)
            + np.array(self.probe_holes_mm[probe_hole])
            - np.array(self.camera_holes_mm[camera_hole])
        )
        return T


def _triples(value: Any, where: str) -> tuple[tuple[float, float, float], ...]:
    if not isinstance(value, list) or not value:
        raise GeometryError(f"{where}: expected a non-empty list of [x, y, z] offsets in mm")
    out = []
    for i, item in enumerate(value):
        if (
            not isinstance(item, list)
            or len(item) != 3
            or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in item)
        ):
            raise GeometryError(f"{where}[{i}]: expected [x, y, z] in mm, got {item!r}")
        out.append((float(item[0]), float(item[1]), float(item[2])))
    return tuple(out)


def parse_geometry(data: dict[str, Any], source: str) -> RigGeometry:
    if data.get("schema") != SCHEMA:
        raise GeometryError(f"{source}: schema must be {SCHEMA!r}, got {data.get('schema')!r}")
    try:
        nominal = _triples([data["nominal"]["camera_from_probe_mm"]], f"{source}: nominal")[0]
        return RigGeometry(
            name=str(data.get("name", Path(source).stem)),
            camera_holes_mm=_triples(data["camera_bracket"]["holes_mm"], f"{source}: camera"),
            probe_holes_mm=_triples(data["probe_bracket"]["holes_mm"], f"{source}: probe"),
            camera_from_probe_mm=nominal,
        )
    except (KeyError, TypeError) as exc:
        raise GeometryError(f"{source}: missing {exc}") from exc


def load_geometry(path: str | Path) -> RigGeometry:
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise GeometryError(f"{p}: cannot read rig geometry: {exc.strerror or exc}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise GeometryError(f"{p}: not valid TOML: {exc}") from exc
    return parse_geometry(data, str(p))
