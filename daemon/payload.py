"""Published JSON payloads (`uscal.calibration/1`, `uscal.status/1`, `uscal.event/1`)."""

from __future__ import annotations

import secrets
import time
from datetime import UTC, datetime
from typing import Any

from uscal.daemon import __version__
from uscal.daemon.calibration import Calibration

CALIBRATION_SCHEMA = "uscal.calibration/1"
STATUS_SCHEMA = "uscal.status/1"
EVENT_SCHEMA = "uscal.event/1"


def new_calibration_id(now: float | None = None) -> str:
    stamp = datetime.fromtimestamp(now or time.time(), UTC).strftime("%Y%m%dT%H%M%SZ")
    return f"cal-{stamp}-{secrets.token_hex(2)}"


def calibration_payload(
    cal: Calibration,
    cal_id: str,
    rig_id: str,
    holes: tuple[int, int],
    detector: str,
    pair_ids: list[int],
) -> dict[str, Any]:
    figures = cal.to_dict()
    return {
        "schema": CALIBRATION_SCHEMA,
        "id": cal_id,
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "rig_id": rig_id,
        "bracket_holes": {"camera": holes[0], "probe": holes[1]},
        "units": {"length": "mm", "image": "px", "angle": "deg"},
        "T_probe_from_image": figures.pop("T_probe_from_image"),
        "T_camera_from_probe": figures.pop("T_camera_from_probe"),
        "T_camera_from_image": figures.pop("T_camera_from_image"),
        "mm_per_px": figures.pop("mm_per_px"),
        "model": figures.pop("model"),
        "cr_mm": figures.pop("cr_mm"),
        "tre_mm": figures.pop("tre_mm"),
        "loo_cr_mm": figures.pop("loo_cr_mm"),
        "loo_tre_mm": figures.pop("loo_tre_mm"),
        "residuals_mm": figures.pop("residuals_mm"),
        "pair_ids": pair_ids,
        "quality": figures,
        "versions": {"uscal": __version__, "detector": detector},
    }


def event(kind: str, message: str, **fields: Any) -> dict[str, Any]:
    return {"schema": EVENT_SCHEMA, "time": time.time(), "kind": kind, "message": message, **fields}
