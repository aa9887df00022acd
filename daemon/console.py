"""The field-service console: a line-oriented shell on a serial port (picocom, screen).

Read-only commands answer at once; commands that change things need the service PIN (kept
as a scrypt hash in the config), asked for without echo, with a lockout after repeated
wrong PINs; a right PIN unlocks writes for `[console] unlock_s`. The daemon's events are
printed as they happen. Bad input (junk, overlong lines, binary noise, floods) gets an
error line and the prompt, never a traceback; the console never stops the daemon.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import logging
import shlex
import time
from collections.abc import Awaitable, Callable
from datetime import UTC, datetime
from typing import Any, Protocol

import serial

from uscal.daemon import __version__
from uscal.daemon.config import ConsoleConfig
from uscal.daemon.console_line import Cancelled, Line, LineEditor, LineError
from uscal.daemon.pin import PinGate
from uscal.daemon.service import Daemon

log = logging.getLogger("uscal.console")

REOPEN_S = 2.0


class Port(Protocol):
    """What the console needs of a serial port: pyserial's Serial, or a pty's master end."""

    def fileno(self) -> int: ...
    def read(self, size: int) -> bytes: ...
    def write(self, data: bytes) -> int | None: ...
    def close(self) -> None: ...


class RecentLog(logging.Handler):
    """The last log lines, for `log [n]`."""

    def __init__(self, size: int = 500) -> None:
        super().__init__(logging.INFO)
        self.lines: collections.deque[str] = collections.deque(maxlen=size)
        self.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))

    def emit(self, record: logging.LogRecord) -> None:
        self.lines.append(self.format(record))


def _ts(t: float) -> str:
    return datetime.fromtimestamp(t, UTC).strftime("%Y-%m-%d %H:%M:%SZ")


Handler = Callable[[list[str]], str | Awaitable[str]]


class Console:
    def __init__(
        self,
        daemon: Daemon,
        cfg: ConsoleConfig,
        open_port: Callable[[], Port] | None = None,
        recent: RecentLog | None = None,
    ) -> None:
        self.daemon = daemon
        self.cfg = cfg
        self.open_port = open_port or self._open_serial
        self.recent = recent
        self.editor = LineEditor()
        self.gate = PinGate(cfg.pin_hash, cfg.max_attempts, cfg.lockout_s) if cfg.pin_hash else None
        self.unlocked_until = 0.0
        self._port: Port | None = None
        self._pending: tuple[str, list[str]] | None = None  # a write waiting for the PIN
        self._window: collections.deque[float] = collections.deque()
        self._flood_warned = False
        self._lost = asyncio.Event()
        self.errors = 0
        self.reads: dict[str, tuple[Handler, str]] = {
            "help": (self._help, "this list"),
            "status": (self._status, "state, progress, faults, current calibration"),
            "calibration": (self._calibration, "[id]  the current (or a stored) calibration"),
            "history": (self._history, "[n]  stored calibrations, newest first"),
            "points": (self._points, "pairs of the open session"),
            "log": (self._log, "[n]  the last n log lines (default 20)"),
            "hw": (self._hw, "camera, grabber, rig board and Zenoh health"),
            "version": (self._version, "software version"),
            "lock": (self._lock, "forget the PIN now"),
        }
        self.writes: dict[str, tuple[Handler, str]] = {
            "start": (self._start, "start a calibration session"),
            "capture": (self._capture, "capture a pair at the current needle position"),
            "finish": (self._finish, "solve with the pairs so far"),
            "abort": (self._abort, "abort the session"),
            "verify": (self._verify, "measure one point against the current calibration"),
            "rollback": (self._rollback, "<id>  make an earlier calibration current"),
            "set": (self._set, "rig-id <id>  rename the rig (Zenoh keys follow)"),
        }

    # -- the port ---------------------------------------------------------------------------
    def _open_serial(self) -> Port:
        port: Port = serial.Serial(self.cfg.port, self.cfg.baud, timeout=0, write_timeout=0.5)
        return port

    async def run(self) -> None:
        """Serve the console until cancelled, reopening the port if it goes away."""
        self.daemon.listeners.append(self._on_event)
        loop = asyncio.get_running_loop()
        warned = ""
        try:
            while True:
                try:
                    port = self.open_port()
                except (serial.SerialException, OSError) as exc:
                    if str(exc) != warned:
                        log.warning("console port %s: %s (retrying)", self.cfg.port, exc)
                        warned = str(exc)
                    await asyncio.sleep(REOPEN_S)
                    continue
                warned = ""
                self._port = port
                self._lost.clear()
                loop.add_reader(port.fileno(), self._on_readable)
                self._write(f"\r\nuscal {__version__} service console: type help\r\n")
                self._prompt()
                try:
                    await self._lost.wait()
                finally:
                    with contextlib.suppress(Exception):
                        loop.remove_reader(port.fileno())
                    with contextlib.suppress(Exception):
                        port.close()
                    self._port = None
                await asyncio.sleep(REOPEN_S)
        finally:
            with contextlib.suppress(ValueError):
                self.daemon.listeners.remove(self._on_event)

    def _write(self, text: str | bytes) -> None:
        if self._port is None:
            return
        data = text.encode("utf-8", "replace") if isinstance(text, str) else text
        try:
            self._port.write(data)
        except (serial.SerialException, OSError) as exc:
            log.debug("console write: %s", exc)

    def _prompt(self) -> None:
        d = self.daemon
        s = d.session
        where = str(d.state) if s is None else f"{d.state} {len(s.pair_ids)}/{s.target}"
        if self._pending is not None:
            self._write("PIN: ")
        else:
            self._write(f"uscal[{where}]> ")

    def _on_readable(self) -> None:
        port = self._port
        if port is None:
            return
        try:
            data = port.read(4096)
        except (serial.SerialException, OSError) as exc:
            log.info("console port closed: %s", exc)
            self._lost.set()
            return
        if not data:
            return
        echo, events = self.editor.feed(data)
        self._write(echo)
        for ev in events:
            if isinstance(ev, Cancelled):
                self._pending = None
                self.editor.echo = True
            elif isinstance(ev, LineError):
                self.errors += 1
                self._reply(f"error: {ev.message}")
                continue
            elif isinstance(ev, Line) and self._admit():
                self.daemon.spawn(self._handle(ev.text))
                continue
            self._prompt()

    def _admit(self) -> bool:
        """Rate limit: True for a line within `max_lines_per_s` over the last second."""
        now = time.monotonic()
        while self._window and now - self._window[0] > 1.0:
            self._window.popleft()
        if len(self._window) >= self.cfg.max_lines_per_s:
            if not self._flood_warned:
                self._reply("error: too many lines per second: input dropped")
                self._flood_warned = True
            return False
        self._flood_warned = False
        self._window.append(now)
        return True

    def _reply(self, text: str) -> None:
        self._write(text.replace("\n", "\r\n") + "\r\n")
        self._prompt()

    def _on_event(self, ev: dict[str, Any]) -> None:
        """Daemon events appear above the prompt as they happen."""
        self._write(f"\r\x1b[K* {ev['kind']}: {ev['message']}\r\n")
        self._prompt()
        if self.editor.echo:
            self._write(bytes(self.editor.buffer))

    # -- lines --------------------------------------------------------------------------------
    async def _handle(self, text: str) -> None:
        try:
            reply = await self._dispatch(text)
        except Exception as exc:  # a bug in one command must not end the console
            log.exception("console command %r failed", text)
            reply = f"error: {type(exc).__name__} in {text.split()[0]!r}: see `log`"
        if reply:
            self._reply(reply)
        else:
            self._prompt()

    async def _dispatch(self, text: str) -> str:
        if self._pending is not None:
            command, args = self._pending
            self._pending = None
            self.editor.echo = True
            return await self._with_pin(command, args, text)
        if not text:
            return ""
        try:
            words = shlex.split(text)
        except ValueError as exc:
            return f"error: {exc}"
        name, args = words[0].lower(), words[1:]
        if name in self.reads:
            return await self._call(self.reads[name][0], args)
        if name in self.writes:
            if self.gate is None:
                return (
                    "error: changes are disabled: set [console] pin_hash in the config "
                    "(`uscal console hash-pin` makes one)"
                )
            if time.monotonic() < self.unlocked_until:
                return await self._call(self.writes[name][0], args)
            locked = self.gate.locked_for()
            if locked > 0:
                return f"error: locked after wrong PINs: try again in {locked:.0f} s"
            self._pending = (name, args)
            self.editor.echo = False
            return ""
        return f"error: unknown command {name!r}: type help"

    async def _with_pin(self, name: str, args: list[str], pin: str) -> str:
        assert self.gate is not None
        locked = self.gate.locked_for()
        if locked > 0:
            return f"error: locked after wrong PINs: try again in {locked:.0f} s"
        ok = await asyncio.to_thread(self.gate.check, pin)
        if not ok:
            log.warning("console: wrong PIN for %r", name)
            locked = self.gate.locked_for()
            if locked > 0:
                log.warning("console: locked for %.0f s after wrong PINs", locked)
                return f"error: wrong PIN: locked for {locked:.0f} s"
            left = self.cfg.max_attempts - self.gate.failures
            return f"error: wrong PIN ({left} tries before a lockout)"
        self.unlocked_until = time.monotonic() + self.cfg.unlock_s
        log.info("console: unlocked for %.0f s", self.cfg.unlock_s)
        return await self._call(self.writes[name][0], args)

    @staticmethod
    async def _call(handler: Handler, args: list[str]) -> str:
        result = handler(args)
        return await result if not isinstance(result, str) else result

    # -- read commands --------------------------------------------------------------------------
    def _help(self, args: list[str]) -> str:
        rows = [f"  {n:<12} {doc}" for n, (_, doc) in self.reads.items()]
        rows += ["changes (need the service PIN):"]
        rows += [f"  {n:<12} {doc}" for n, (_, doc) in self.writes.items()]
        return "commands:\n" + "\n".join(rows)

    def _status(self, args: list[str]) -> str:
        st = self.daemon.get_status()
        progress = st["progress"]
        lines = [
            f"state      {st['state']}"
            + (f" ({progress['pairs']}/{progress['target']} pairs)" if progress else ""),
            f"rig        {st['rig_id']}",
            f"message    {st['message']}",
            f"current    {st['current_calibration'] or '(none)'}",
            f"holes      {st['holes'] or 'unknown'}",
            f"water      {st['water'] or 'unknown'}",
            f"uptime     {st['uptime_s']:.0f} s",
            f"signing    key {st['signing_key_id']} (robots verify with its .pub)",
        ]
        lines += [f"FAULT      {dev}: {why}" for dev, why in st["faults"].items()]
        return "\n".join(lines)

    def _calibration(self, args: list[str]) -> str:
        d = self.daemon
        if args:
            cal = d.store.calibration(args[0])
            if cal is None:
                return f"error: no calibration {args[0]!r} (see history)"
        elif d.last_calibration is None:
            return "no calibration yet"
        else:
            cal = d.last_calibration
        rows = "\n".join(
            "  " + "  ".join(f"{v:10.4f}" for v in r) for r in cal["T_probe_from_image"]
        )
        return (
            f"{cal['id']}  {cal['created']}  model {cal['model']}\n"
            f"CR {cal['cr_mm']:.3f} mm  TRE {cal['tre_mm']:.3f} mm  "
            f"leave-one-out TRE {cal['loo_tre_mm'] or float('nan'):.3f} mm  "
            f"pairs {len(cal['pair_ids'])}\n"
            f"mm/px {cal['mm_per_px'][0]:.4f} x {cal['mm_per_px'][1]:.4f}  holes "
            f"{cal['bracket_holes']}\nT_probe_from_image (mm per px, mm):\n{rows}"
        )

    def _history(self, args: list[str]) -> str:
        n = _count(args, 10)
        entries = self.daemon.store.history(n)
        if not entries:
            return "no calibrations stored"
        lines = [
            f"{'*' if e.current else ' '} {e.id}  {_ts(e.created)}  {e.model:<11} "
            f"TRE {e.tre_mm:.2f} mm  {e.pairs} pairs"
            for e in entries
        ]
        lines += [
            f"  {_ts(t)} {action}: {detail.get('from')} -> {detail.get('to')} ({detail.get('why')})"
            for t, action, detail in self.daemon.store.audit(5)
        ]
        return "\n".join(lines)

    def _points(self, args: list[str]) -> str:
        s = self.daemon.session
        if s is None:
            return "no session open"
        pairs = self.daemon.store.pairs(s.id)
        lines = [f"session {s.id}: {len(pairs)}/{s.target} pairs, holes {s.holes}"]
        lines += [
            f"  pair {p.id:>4}: image ({p.u:7.1f}, {p.v:7.1f}) px  camera "
            f"({p.x:7.1f}, {p.y:7.1f}, {p.z:7.1f}) mm"
            for p in pairs
        ]
        return "\n".join(lines)

    def _log(self, args: list[str]) -> str:
        if self.recent is None:
            return "no log kept"
        n = _count(args, 20)
        return "\n".join(list(self.recent.lines)[-n:]) or "(empty)"

    def _hw(self, args: list[str]) -> str:
        hw = self.daemon.get_status()["hardware"]
        lines = []
        for name, info in hw.items():
            fields = ", ".join(f"{k} {v}" for k, v in info.items() if v not in ("", None))
            lines.append(f"{name:<11} {fields}")
        return "\n".join(lines)

    def _version(self, args: list[str]) -> str:
        return f"uscal {__version__}"

    def _lock(self, args: list[str]) -> str:
        self.unlocked_until = 0.0
        return "locked"

    # -- write commands -------------------------------------------------------------------------
    def _start(self, args: list[str]) -> str:
        return "" if self.daemon.start_session() else f"error: {self.daemon.last_message}"

    async def _capture(self, args: list[str]) -> str:
        await self.daemon.capture()
        return ""

    async def _finish(self, args: list[str]) -> str:
        await self.daemon.finish()
        return ""

    def _abort(self, args: list[str]) -> str:
        if self.daemon.session is None:
            return "no session open"
        self.daemon.abort("aborted from the console")
        return ""

    async def _verify(self, args: list[str]) -> str:
        await self.daemon.verify()
        return ""

    def _rollback(self, args: list[str]) -> str:
        if len(args) != 1:
            return "usage: rollback <id>  (ids: history)"
        return (
            "" if self.daemon.rollback(args[0], "console") else f"error: {self.daemon.last_message}"
        )

    def _set(self, args: list[str]) -> str:
        if len(args) != 2 or args[0] != "rig-id":
            return "usage: set rig-id <id>"
        return "" if self.daemon.set_rig_id(args[1]) else f"error: {self.daemon.last_message}"


def _count(args: list[str], default: int) -> int:
    if args and args[0].isdigit():
        return max(1, min(int(args[0]), 500))
    return default


def recent_log() -> RecentLog:
    """Keep the last log lines for the console's `log` command (one keeper per process)."""
    logger = logging.getLogger("uscal")
    for handler in logger.handlers:
        if isinstance(handler, RecentLog):
            return handler
    keeper = RecentLog()
    logger.addHandler(keeper)
    return keeper


async def serve_daemon(daemon: Daemon, console: Console | None, stop: asyncio.Event) -> None:
    """The daemon and its console until `stop` is set."""
    console_task = asyncio.create_task(console.run(), name="console") if console else None
    try:
        await daemon.run(stop)
    finally:
        if console_task is not None:
            console_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await console_task
