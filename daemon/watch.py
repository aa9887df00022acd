"""`uscal watch`: what a robot arm sees. Fetches the current calibration, then subscribes."""

from __future__ import annotations

import json
import queue
import time
from typing import Any

from uscal.daemon.config import ZenohConfig
from uscal.daemon.publish import open_session


def _line(payload: dict[str, Any]) -> str:
    return (
        f"{payload.get('id')}: {payload.get('model')} TRE {payload.get('tre_mm', 0):.3f} mm, "
        f"leave-one-out {payload.get('loo_tre_mm') or 0:.3f} mm, T_probe_from_image "
        f"{json.dumps(payload.get('T_probe_from_image'))}"
    )


def watch(connect: list[str], rig_id: str, count: int, timeout: float) -> int:
    key = f"uscal/{rig_id}/calibration"
    inbox: queue.Queue[bytes] = queue.Queue()
    session = open_session(ZenohConfig(mode="peer", connect=connect))
    try:
        sub = session.declare_subscriber(key, lambda s: inbox.put(s.payload.to_bytes()))
        for reply in session.get(key, timeout=2.0):
            if reply.ok is not None:
                inbox.put(reply.ok.payload.to_bytes())
        seen: set[str] = set()
        received = 0
        deadline = time.monotonic() + timeout if timeout > 0 else None
        while count == 0 or received < count:
            wait = None if deadline is None else max(0.0, deadline - time.monotonic())
            try:
                raw = inbox.get(timeout=wait)
            except queue.Empty:
                print(f"uscal watch: no calibration on {key} within {timeout:.0f} s")
                return 1
            payload = json.loads(raw)
            if payload.get("id") in seen:
                continue
            seen.add(payload.get("id"))
            received += 1
            print(_line(payload), flush=True)
        sub.undeclare()
        return 0
    finally:
        session.close()
