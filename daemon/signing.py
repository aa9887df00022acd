"""Ed25519 signatures on calibrations: only this daemon's key makes a valid calibration.

The key is created on first start (PKCS#8 PEM, mode 0600, next to the database unless
`[store] signing_key` names a file) with its public half beside it (`.pub`) for the robots.
The signature covers the canonical form of the payload: the JSON of every field except
`signature`, keys sorted, no spaces, UTF-8 (`canonical`). `uscal.client` verifies it.
"""

from __future__ import annotations

import base64
import contextlib
import hashlib
import json
import logging
import os
from pathlib import Path
from typing import Any

from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

log = logging.getLogger("uscal.signing")

ALGORITHM = "Ed25519"


class SigningKeyError(RuntimeError):
    """The signing key cannot be read or created, with the path and the remedy."""


def canonical(payload: dict[str, Any]) -> bytes:
    body = {k: v for k, v in payload.items() if k != "signature"}
    return json.dumps(
        body, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False
    ).encode()


def key_id(public: Ed25519PublicKey) -> str:
    raw = public.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)
    return hashlib.sha256(raw).hexdigest()[:16]


def public_pem(public: Ed25519PublicKey) -> bytes:
    return public.public_bytes(
        serialization.Encoding.PEM, serialization.PublicFormat.SubjectPublicKeyInfo
    )


def load_or_create(path: Path) -> Ed25519PrivateKey:
    """The daemon's signing key; created (0600, atomically) when the file does not exist."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return _create(path)
    except OSError as exc:
        raise SigningKeyError(f"cannot read the signing key {path}: {exc}") from exc
    try:
        key = serialization.load_pem_private_key(data, password=None)
    except ValueError as exc:
        raise SigningKeyError(
            f"{path} is not a PEM private key ({exc}): restore it from the backup, or delete "
            "it to make a new one (robots must then be given the new .pub)"
        ) from exc
    if not isinstance(key, Ed25519PrivateKey):
        raise SigningKeyError(f"{path} holds a {type(key).__name__}, not an Ed25519 key")
    return key


def _create(path: Path) -> Ed25519PrivateKey:
    key = Ed25519PrivateKey.generate()
    pem = key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "wb") as f:
            f.write(pem)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        path.with_suffix(".pub").write_bytes(public_pem(key.public_key()))
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise SigningKeyError(f"cannot create the signing key {path}: {exc}") from exc
    log.warning(
        "created a new calibration signing key %s (key id %s); give robots %s",
        path,
        key_id(key.public_key()),
        path.with_suffix(".pub"),
    )
    return key


def sign(payload: dict[str, Any], key: Ed25519PrivateKey) -> dict[str, Any]:
    """The payload with its `signature` field."""
    value = base64.b64encode(key.sign(canonical(payload))).decode()
    return payload | {
        "signature": {"alg": ALGORITHM, "key_id": key_id(key.public_key()), "value": value}
    }
