"""Signed calibrations: the daemon's key signs, uscal.client verifies and rejects the rest."""

from __future__ import annotations

import asyncio
import json
import stat
import time
from pathlib import Path

import pytest
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from uscal.client import SignatureError, fetch, load_public_key, subscribe, verify
from uscal.daemon.signing import SigningKeyError, load_or_create, sign
from uscal.daemon.sim.stack import running_sim


def _payload() -> dict[str, object]:
    return {"schema": "uscal.calibration/1", "id": "cal-x", "tre_mm": 0.5, "T": [[1.0, 2.5]]}


def test_sign_verify_and_every_kind_of_tampering(tmp_path: Path) -> None:
    key = load_or_create(tmp_path / "signing.key")
    public = load_public_key(tmp_path / "signing.pub")
    signed = sign(_payload(), key)
    assert verify(json.loads(json.dumps(signed)), public) == signed  # survives the wire
    tampered = json.loads(json.dumps(signed))
    tampered["tre_mm"] = 0.4
    with pytest.raises(SignatureError, match="does not match its content"):
        verify(tampered, public)
    with pytest.raises(SignatureError, match="is not signed"):
        verify(_payload(), public)
    stranger = sign(_payload(), Ed25519PrivateKey.generate())
    with pytest.raises(SignatureError, match="another rig's daemon, or a forgery"):
        verify(stranger, public)
    forged = json.loads(json.dumps(signed))
    forged["signature"]["value"] = "!!notbase64"
    with pytest.raises(SignatureError):
        verify(forged, public)


def test_the_key_is_private_persistent_and_a_bad_file_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "state" / "signing.key"
    first = load_or_create(path)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    again = load_or_create(path)
    assert first.public_key().public_bytes_raw() == again.public_key().public_bytes_raw()
    path.write_text("garbage")
    with pytest.raises(SigningKeyError, match=r"not a PEM private key.*restore it"):
        load_or_create(path)


def test_published_calibrations_verify_and_a_forged_put_is_rejected(tmp_path: Path) -> None:
    from tests.test_console import _subscribe

    async def scenario() -> None:
        from uscal.daemon.sim.rig import operate

        async with running_sim(tmp_path, points=6) as r:
            public = load_public_key(r.config.store.signing_key_path.with_suffix(".pub"))
            robot, _, _ = _subscribe(r.config.zenoh.listen[0], r.config.rig.id)
            good: list[dict[str, object]] = []
            rejected: list[str] = []
            sub = subscribe(robot, r.config.rig.id, public, good.append, rejected.append)
            await asyncio.sleep(0.5)
            assert await operate(r.rig, 6)
            for _ in range(100):
                if good:
                    break
                await asyncio.sleep(0.05)
            assert good and good[-1]["id"] == r.daemon.last_calibration["id"]  # type: ignore[index]
            assert fetch(robot, r.config.rig.id, public)["id"] == good[-1]["id"]
            # A calibration with a better-looking TRE arrives on the key (put here from the
            # robot's own session, which zenoh delivers locally: no routing to wait for).
            forged = dict(good[-1]) | {"tre_mm": 0.01}
            robot.put(f"uscal/{r.config.rig.id}/calibration", json.dumps(forged).encode())
            deadline = time.monotonic() + 5
            while not rejected and time.monotonic() < deadline:
                await asyncio.sleep(0.05)
            assert rejected and "does not match its content" in rejected[0]
            assert len(good) == 1  # the forgery never reached the robot's callback
            sub.undeclare()
            robot.close()

    asyncio.run(scenario())
