"""The small physical model behind the simulated MCU: the sink's water and the pump."""

from __future__ import annotations

import threading
import time

from uscal.firmware_bridge.firmware import messages as m

LOW_SWITCH = 0.08  # fraction of the working level where the low float switch turns wet


class Sink:
    """Water level as a fraction of the working level, moved by the pump at set rates."""

    def __init__(self, fill_s: float, drain_s: float | None = None, level: float = 0.0) -> None:
        self.fill_s = fill_s
        self.drain_s = fill_s if drain_s is None else drain_s
        self._level = level
        self._pump = m.PUMP_STOP
        self._t = time.monotonic()
        self._lock = threading.Lock()

    def _advance(self) -> None:
        now = time.monotonic()
        dt, self._t = now - self._t, now
        if self._pump == m.PUMP_FILL:
            self._level = min(1.05, self._level + (dt / self.fill_s if self.fill_s else 1.05))
        elif self._pump == m.PUMP_DRAIN:
            self._level = max(0.0, self._level - (dt / self.drain_s if self.drain_s else 1.05))

    def set_pump(self, cmd: int) -> None:
        with self._lock:
            self._advance()
            self._pump = cmd

    @property
    def level(self) -> float:
        with self._lock:
            self._advance()
            return self._level

    def switches(self) -> tuple[bool, bool]:
        level = self.level
        return level >= LOW_SWITCH, level >= 1.0

    @property
    def wet(self) -> bool:
        """Water up to the needle (refraction in the camera's view): the low switch is wet.

        The low switch sits below the lowest needle tip, so "dry" on the sensor means no
        water in the camera's optical path to the tip.
        """
        return self.level >= LOW_SWITCH

    @property
    def full(self) -> bool:
        return self.level >= 1.0
