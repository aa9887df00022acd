"""The field-service PIN: kept only as a salted scrypt hash, checked with a growing lockout.

Hash format: ``scrypt$N$r$p$<salt hex>$<key hex>`` (what `uscal console hash-pin` prints).
After `max_attempts` wrong PINs in a row the console locks for `lockout_s`, doubling with
each further lockout until a right PIN resets it.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import time
from dataclasses import dataclass

N, R, P = 2**14, 8, 1


class PinFormatError(ValueError):
    """A pin_hash value that is not in the scrypt$N$r$p$salt$key format."""


def hash_pin(pin: str, salt: bytes | None = None) -> str:
    salt = salt if salt is not None else os.urandom(16)
    key = hashlib.scrypt(pin.encode(), salt=salt, n=N, r=R, p=P, dklen=32)
    return f"scrypt${N}${R}${P}${salt.hex()}${key.hex()}"


def parse_hash(value: str) -> tuple[int, int, int, bytes, bytes]:
    parts = value.split("$")
    try:
        if len(parts) != 6 or parts[0] != "scrypt":
            raise ValueError
        n, r, p = int(parts[1]), int(parts[2]), int(parts[3])
        salt, key = bytes.fromhex(parts[4]), bytes.fromhex(parts[5])
    except ValueError as exc:
        raise PinFormatError(
            "expected scrypt$N$r$p$salt$key as `uscal console hash-pin` prints it"
        ) from exc
    if n < 2**10 or n & (n - 1) or not 1 <= r <= 64 or not 1 <= p <= 16 or len(key) < 16:
        raise PinFormatError("scrypt parameters out of range (N a power of two >= 1024)")
    return n, r, p, salt, key


def verify_pin(pin: str, stored: str) -> bool:
    n, r, p, salt, key = parse_hash(stored)
    candidate = hashlib.scrypt(pin.encode(), salt=salt, n=n, r=r, p=p, dklen=len(key))
    return hmac.compare_digest(candidate, key)


@dataclass
class PinGate:
    """Counts wrong PINs and locks; `clock` is injectable for tests."""

    stored_hash: str
    max_attempts: int = 5
    lockout_s: float = 60.0
    clock: object = time.monotonic
    failures: int = 0
    lockouts: int = 0
    locked_until: float = 0.0

    def _now(self) -> float:
        return float(self.clock())  # type: ignore[operator]

    def locked_for(self) -> float:
        """Seconds left of the lockout (0 when not locked)."""
        return max(0.0, self.locked_until - self._now())

    def check(self, pin: str) -> bool:
        """True for the right PIN; a wrong one counts towards the lockout. Never while locked."""
        if self.locked_for() > 0:
            return False
        if verify_pin(pin, self.stored_hash):
            self.failures = 0
            self.lockouts = 0
            return True
        self.failures += 1
        if self.failures >= self.max_attempts:
            self.locked_until = self._now() + self.lockout_s * 2**self.lockouts
            self.lockouts += 1
            self.failures = 0
        return False
