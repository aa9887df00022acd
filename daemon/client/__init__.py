"""uscal.client: what a robot arm needs to get calibrations it can trust.

    from uscal.client import load_public_key, fetch, subscribe
    key = load_public_key("/etc/robot/uscal-rig-01.pub")      # the daemon's signing.pub
    cal = fetch(session, "rig-01", key)                       # the current one, verified
    sub = subscribe(session, "rig-01", key, on_calibration)   # each new one, verified

Every payload is checked before it is handed over: schema, an Ed25519 signature by the
expected key over the canonical form (uscal.daemon.signing). Unsigned, tampered or foreign
calibrations raise SignatureError (fetch) or go to `on_rejected` (subscribe), never to the
robot's callback.
"""

from __future__ import annotations

import base64
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey

from uscal.daemon.signing import ALGORITHM, canonical, key_id

SCHEMA = "uscal.calibration/1"


class SignatureError(ValueError):
    """A calibration that must not be used, and why."""


def load_public_key(path: str | Path) -> Ed25519PublicKey:
    key = serialization.load_pem_public_key(Path(path).read_bytes())
    if not isinstance(key, Ed25519PublicKey):
        raise SignatureError(f"{path} is not an Ed25519 public key")
    return key


def verify(payload: dict[str, Any], public_key: Ed25519PublicKey) -> dict[str, Any]:
    """The payload when it is a calibration signed by `public_key`; SignatureError if not."""
    if not isinstance(payload, dict) or payload.get("schema") != SCHEMA:
        raise SignatureError(f"not a {SCHEMA} payload")
    sig = payload.get("signature")
    if not isinstance(sig, dict):
        raise SignatureError(f"calibration {payload.get('id')} is not signed")
    if sig.get("alg") != ALGORITHM:
        raise SignatureError(f"signature algorithm {sig.get('alg')!r}, expected {ALGORITHM}")
    if sig.get("key_id") != key_id(public_key):
        raise SignatureError(
            f"signed by key {sig.get('key_id')}, expected {key_id(public_key)}: another rig's "
            "daemon, or a forgery"
        )
    try:
        public_key.verify(
            base64.b64decode(str(sig.get("value")), validate=True), canonical(payload)
        )
    except (InvalidSignature, ValueError) as exc:
        raise SignatureError(
            f"calibration {payload.get('id')}: the signature does not match its content "
            "(tampered or corrupted)"
        ) from exc
    return payload


def decode(raw: bytes, public_key: Ed25519PublicKey) -> dict[str, Any]:
    try:
        payload = json.loads(raw)
    except (ValueError, UnicodeDecodeError) as exc:
        raise SignatureError(f"not JSON: {exc}") from exc
    return verify(payload, public_key)


def fetch(
    session: Any, rig_id: str, public_key: Ed25519PublicKey, timeout: float = 2.0
) -> dict[str, Any]:
    """The rig's current calibration, verified (a zenoh get on uscal/<rig>/calibration)."""
    problems = []
    for reply in session.get(f"uscal/{rig_id}/calibration", timeout=timeout):
        if reply.ok is None:
            continue
        try:
            return decode(reply.ok.payload.to_bytes(), public_key)
        except SignatureError as exc:
            problems.append(str(exc))
    raise SignatureError(
        "no valid calibration from uscal/"
        + rig_id
        + ("; " + "; ".join(problems) if problems else "")
    )


def subscribe(
    session: Any,
    rig_id: str,
    public_key: Ed25519PublicKey,
    on_calibration: Callable[[dict[str, Any]], None],
    on_rejected: Callable[[str], None] | None = None,
) -> Any:
    """A zenoh subscriber that hands over only verified calibrations; keep it referenced."""

    def handle(sample: Any) -> None:
        try:
            payload = decode(sample.payload.to_bytes(), public_key)
        except SignatureError as exc:
            if on_rejected is not None:
                on_rejected(str(exc))
            return
        on_calibration(payload)

    return session.declare_subscriber(f"uscal/{rig_id}/calibration", handle)
