"""Read PAIRS.csv (header `u,v,x,y,z`) for the offline solve, naming the row at fault."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from uscal.daemon.calibration import SolveInputError

COLUMNS = ("u", "v", "x", "y", "z")


def read_pairs(path: str | Path) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise SolveInputError(f"{p}: cannot read: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise SolveInputError(f"{p}: not a UTF-8 text file") from exc
    reader = csv.reader(text.splitlines())
    header = [h.strip() for h in next(reader, [])]
    if tuple(header) != COLUMNS:
        raise SolveInputError(f"{p}: header must be {','.join(COLUMNS)}, got {','.join(header)!r}")
    rows = []
    for line_no, row in enumerate(reader, start=2):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != len(COLUMNS):
            raise SolveInputError(f"{p}: line {line_no}: expected 5 values, got {len(row)}")
        values = []
        for name, cell in zip(COLUMNS, row, strict=True):
            try:
                value = float(cell)
            except ValueError:
                raise SolveInputError(
                    f"{p}: line {line_no}: {name} = {cell.strip()!r} is not a number"
                ) from None
            if not math.isfinite(value):
                raise SolveInputError(f"{p}: line {line_no}: {name} = {cell.strip()} is not finite")
            values.append(value)
        rows.append(values)
    if not rows:
        raise SolveInputError(f"{p}: no pairs after the header")
    arr = np.array(rows)
    return arr[:, :2], arr[:, 2:]


def parse_translation(text: str) -> NDArray[np.float64]:
    """T_camera_from_probe from 'TX,TY,TZ' (mm)."""
    parts = text.split(",")
    try:
        values = [float(v) for v in parts]
    except ValueError:
        raise SolveInputError(
            f"--camera-from-probe {text!r}: expected three numbers TX,TY,TZ in mm"
        ) from None
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise SolveInputError(
            f"--camera-from-probe {text!r}: expected three finite numbers TX,TY,TZ"
        )
    T = np.eye(4)
    T[:3, 3] = values
    return T


def read_matrix(path: str | Path) -> NDArray[np.float64]:
    """A full 4x4 T_camera_from_probe from a text file (4 rows of 4 numbers)."""
    try:
        arr = np.loadtxt(path, delimiter=None, ndmin=2)
    except (OSError, ValueError) as exc:
        raise SolveInputError(f"{path}: cannot read a 4x4 matrix: {exc}") from exc
    return np.asarray(arr, dtype=float)
