"""`uscal needle IMAGE...`: find the needle tip in image files (field service, new probes).

Prints one line per image, or with --json one JSON object per image and line: file, found,
tip_u, tip_v (the file's own pixels: u right, v down, origin top-left), direction (unit
insertion vector), confidence, reason.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import TextIO

import cv2
import numpy as np

from uscal.models.needle.infer import ModelError, load_detector
from uscal.models.needle.tip import TipResult


def run(files: list[Path], kind: str, insertion: str, as_json: bool, out: TextIO) -> int:
    """0 when every file was read (found or not), 2 when a file could not be read."""
    try:
        find = load_detector(kind)
    except ModelError as exc:
        print(f"uscal needle: {exc}", file=sys.stderr)
        return 3
    status = 0
    for path in files:
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if image is None:
            result = TipResult(False, reason="cannot read the file as an image (PNG or JPEG)")
            status = 2
        else:
            if image.ndim == 3 and image.shape[2] == 4:
                image = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
            if image.dtype != "uint8":
                result = TipResult(False, reason=f"{image.dtype} pixels: give an 8-bit image")
                status = 2
            else:
                result = find.find_tip(np.asarray(image, np.uint8), insertion)
        print(_line(path, result, as_json), file=out, flush=True)
    return status


def _line(path: Path, r: TipResult, as_json: bool) -> str:
    if as_json:
        return json.dumps(
            {
                "file": str(path),
                "found": r.found,
                "tip_u": r.tip[0] if r.tip else None,
                "tip_v": r.tip[1] if r.tip else None,
                "direction": list(r.direction) if r.direction else None,
                "confidence": round(r.confidence, 4),
                "reason": r.reason,
            }
        )
    if r.found and r.tip and r.direction:
        return (
            f"{path}: tip ({r.tip[0]:.2f}, {r.tip[1]:.2f}) px, direction "
            f"({r.direction[0]:.3f}, {r.direction[1]:.3f}), confidence {r.confidence:.2f}"
        )
    return f"{path}: no tip: {r.reason}"
