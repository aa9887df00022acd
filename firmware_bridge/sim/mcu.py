"""Runs the firmware's own `Firmware` class under CPython on a virtual HAL and a pty.

The host opens `port_path`, a stable symlink to the pty's slave end (as udev gives the real
board a stable name), so `unplug()` / `plug()` can swap the pty under it like a USB replug.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import threading
import time
import tty
from pathlib import Path

from uscal.firmware_bridge.firmware import messages as m
from uscal.firmware_bridge.firmware.app import Firmware
from uscal.firmware_bridge.sim.physics import Sink


class VirtualHal:
    """Pins, level switches, pump relay, LED, UART and watchdog of a simulated board."""

    def __init__(self, sink: Sink, holes: tuple[int, int] = (0, 0)) -> None:
        self.sink = sink
        self.buttons = [False] * len(m.BUTTON_NAMES)
        self.holes = list(holes)
        self.led = m.LED_OFF
        self.led_history: list[int] = []
        self.led_lit = False
        self.led_toggles = 0
        self.pump = m.PUMP_STOP
        self.fd: int | None = None
        self._t0 = time.monotonic()

    def ticks_ms(self) -> int:
        return int((time.monotonic() - self._t0) * 1000) & 0x3FFFFFFF

    def button_pressed(self, i: int) -> bool:
        return self.buttons[i]

    def hole_pins(self, bracket: int) -> list[bool]:
        return [i == self.holes[bracket] for i in range(5)]

    def level_switches(self) -> tuple[bool, bool]:
        return self.sink.switches()

    def set_pump(self, cmd: int) -> None:
        self.pump = cmd
        self.sink.set_pump(cmd)

    def set_led(self, pattern: int) -> None:
        self.led = pattern
        self.led_history.append(pattern)

    def led_pin(self, on: bool) -> None:
        if on != self.led_lit:
            self.led_toggles += 1
        self.led_lit = on

    def read(self) -> bytes:
        if self.fd is None:
            return b""
        try:
            data = os.read(self.fd, 512)
        except (BlockingIOError, OSError):
            return b""
        return data

    def write(self, data: bytes) -> None:
        if self.fd is None:
            return
        # Like USB CDC with no host reading: what does not fit is lost.
        with contextlib.suppress(BlockingIOError, OSError):
            os.write(self.fd, data)

    def feed_watchdog(self) -> None:
        """Nothing bites in the simulator; the board's machine.WDT is in main.py."""

    def reset_reason(self) -> int:
        return m.RESET_POWER_ON


class SimMcu:
    """A simulated rig board on a pty, stepping the firmware every `period_s` in a thread."""

    def __init__(
        self, port_path: Path, sink: Sink, holes: tuple[int, int] = (0, 0), period_s: float = 0.002
    ) -> None:
        self.port_path = Path(port_path)
        self.hal = VirtualHal(sink, holes)
        self.period_s = period_s
        self._slave: int | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._presses: list[tuple[float, int, bool]] = []
        self.firmware: Firmware | None = None

    def start(self) -> SimMcu:
        self.plug()
        self._thread = threading.Thread(target=self._run, name="sim-mcu", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
        self.unplug()

    def plug(self) -> None:
        """Connect a fresh pty (a USB plug-in): the board boots and says HELLO."""
        master, slave = os.openpty()
        tty.setraw(slave)
        fcntl.fcntl(master, fcntl.F_SETFL, fcntl.fcntl(master, fcntl.F_GETFL) | os.O_NONBLOCK)
        tmp = self.port_path.with_name(self.port_path.name + ".new")
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        tmp.symlink_to(os.ttyname(slave))
        tmp.replace(self.port_path)
        with self._lock:
            self._slave = slave
            self.hal.fd = master
            self.firmware = Firmware(self.hal)

    def unplug(self) -> None:
        """Take the board away: the pty closes and the stable name disappears."""
        with self._lock:
            fds = [self.hal.fd, self._slave]
            self.hal.fd = None
            self._slave = None
            self.firmware = None
        with contextlib.suppress(FileNotFoundError):
            self.port_path.unlink()
        for fd in fds:
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)

    def press(self, button: int, hold_s: float = 0.1) -> None:
        """The operator presses a button for `hold_s` seconds (returns at once)."""
        now = time.monotonic()
        with self._lock:
            self._presses += [(now, button, True), (now + hold_s, button, False)]

    def set_holes(self, camera_hole: int, probe_hole: int) -> None:
        self.hal.holes = [camera_hole, probe_hole]

    @property
    def led(self) -> int:
        return self.hal.led

    def _run(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic()
            with self._lock:
                due = [p for p in self._presses if p[0] <= now]
                self._presses = [p for p in self._presses if p[0] > now]
                for _, button, down in due:
                    self.hal.buttons[button] = down
                if self.firmware is not None:
                    self.firmware.poll()
            time.sleep(self.period_s)
