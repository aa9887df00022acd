"""The host's asyncio link to the rig MCU over pyserial.

Opens the port by path (a udev name is best), says HOST_HELLO and checks the MCU's HELLO,
hands typed messages to the daemon, acknowledges reliable MCU events and drops repeats,
retransmits commands until acknowledged, sends heartbeats, notices a silent MCU, and
reconnects after an unplug without restarting the daemon.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import serial

from uscal.firmware_bridge.firmware import messages as m
from uscal.firmware_bridge.protocol import (
    FrameDecoder,
    Message,
    ProtocolError,
    decode_message,
    encode_frame,
    encode_message,
)

log = logging.getLogger("uscal.mcu")

HEARTBEAT_S = 0.5
RETRY_S = 0.15
COMMAND_TRIES = 5
RECONNECT_S = 0.5


@dataclass(frozen=True)
class LinkState:
    """The link came up (`up`) or was lost (`lost`), with the reason."""

    up: bool
    reason: str


McuEvent = Message | LinkState
Traffic = Callable[[str, Message], None]  # direction ("->" to the MCU, "<-" from it), message


class McuLink:
    def __init__(
        self,
        port: str,
        on_event: Callable[[McuEvent], None],
        baud: int = 115200,
        heartbeat_timeout_s: float = 2.0,
        on_traffic: Traffic | None = None,
    ) -> None:
        self.port = port
        self.baud = baud
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.on_event = on_event
        self.on_traffic = on_traffic
        self.decoder = FrameDecoder()
        self._serial: serial.Serial | None = None
        self._seq = 0
        self._acks: dict[int, asyncio.Future[None]] = {}
        self._last_rx = 0.0
        self._last_button: int | None = None
        self._connected = asyncio.Event()
        self._lost = asyncio.Event()
        self.hello: Message | None = None
        self.bad_messages = 0
        self.reconnects = 0
        self.duplicates_dropped = 0
        self.last_error = ""

    # -- public ----------------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        return self._connected.is_set()

    async def wait_connected(self, timeout: float) -> bool:
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._connected.wait(), timeout)
        return self.connected

    async def run(self) -> None:
        """Connect, serve and reconnect until cancelled."""
        while True:
            try:
                await self._session()
            except asyncio.CancelledError:
                self._close()
                raise
            self.reconnects += 1
            await asyncio.sleep(RECONNECT_S)

    async def command(self, kind: int, *fields: int) -> bool:
        """Send a reliable command; True once the MCU acknowledged it."""
        if not self.connected:
            return False
        seq = self._next_seq()
        future: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        self._acks[seq] = future
        try:
            for _ in range(COMMAND_TRIES):
                self._write(Message(kind, seq, tuple(fields)))
                try:
                    await asyncio.wait_for(asyncio.shield(future), RETRY_S)
                    return True
                except TimeoutError:
                    if not self._connected.is_set():
                        return False
            return False
        finally:
            self._acks.pop(seq, None)

    def get_status(self) -> dict[str, Any]:
        hello = self.hello
        return {
            "port": self.port,
            "connected": self.connected,
            "firmware": f"{hello.fields[1]}.{hello.fields[2]}" if hello else None,
            "protocol": hello.fields[0] if hello else None,
            "bad_frames": self.decoder.bad_frames,
            "bad_messages": self.bad_messages,
            "duplicates_dropped": self.duplicates_dropped,
            "reconnects": self.reconnects,
            "last_error": self.last_error,
        }

    # -- internals -------------------------------------------------------------------------
    def _next_seq(self) -> int:
        self._seq = (self._seq + 1) & 0xFF
        return self._seq

    def _write(self, msg: Message) -> None:
        if self._serial is None:
            return
        if self.on_traffic is not None:
            self.on_traffic("->", msg)
        try:
            self._serial.write(encode_frame(encode_message(msg)))
        except (serial.SerialException, OSError) as exc:
            self._fail(f"write failed: {exc}")

    async def _session(self) -> None:
        loop = asyncio.get_running_loop()
        try:
            self._serial = serial.Serial(self.port, self.baud, timeout=0, write_timeout=0.5)
        except (serial.SerialException, OSError) as exc:
            reason = f"cannot open MCU port {self.port}: {exc}"
            if reason != self.last_error:
                log.warning("%s (is the rig board plugged in?)", reason)
            self.last_error = reason
            return
        self._lost.clear()
        self.decoder = FrameDecoder()
        self._last_rx = time.monotonic()
        loop.add_reader(self._serial.fileno(), self._on_readable)
        self._write(Message(m.HOST_HELLO, self._next_seq(), (m.PROTOCOL_VERSION,)))
        try:
            while not self._lost.is_set():
                self._write(Message(m.HEARTBEAT, self._next_seq(), (0, 0)))
                silent = time.monotonic() - self._last_rx
                if silent > self.heartbeat_timeout_s:
                    self._fail(f"MCU silent for {silent:.1f} s (heartbeat timeout)")
                    break
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._lost.wait(), HEARTBEAT_S)
        finally:
            self._close()

    def _close(self) -> None:
        ser, self._serial = self._serial, None
        if ser is not None:
            with contextlib.suppress(Exception):
                asyncio.get_running_loop().remove_reader(ser.fileno())
            with contextlib.suppress(Exception):
                ser.close()
        if self._connected.is_set():
            self._connected.clear()
            self.on_event(LinkState(False, self.last_error or "closed"))

    def _fail(self, reason: str) -> None:
        self.last_error = reason
        log.warning("MCU link lost: %s", reason)
        self._lost.set()

    def _on_readable(self) -> None:
        ser = self._serial
        if ser is None:
            return
        try:
            data = ser.read(ser.in_waiting or 1)
        except (serial.SerialException, OSError) as exc:
            asyncio.get_running_loop().remove_reader(ser.fileno())
            self._fail(f"read failed ({exc}); was the board unplugged?")
            return
        for payload in self.decoder.feed(data):
            try:
                msg = decode_message(payload)
            except ProtocolError as exc:
                self.bad_messages += 1
                log.warning("bad message from MCU dropped: %s", exc)
                continue
            self._last_rx = time.monotonic()
            if self.on_traffic is not None:
                self.on_traffic("<-", msg)
            self._dispatch(msg)

    def _dispatch(self, msg: Message) -> None:
        if msg.type != m.HEARTBEAT:
            log.debug("from MCU: %s seq %d %s", msg.name, msg.seq, msg.fields)
        if msg.type == m.ACK:
            future = self._acks.get(msg.fields[0])
            if future is not None and not future.done():
                future.set_result(None)
            return
        if msg.type in m.RELIABLE:
            self._write(Message(m.ACK, self._next_seq(), (msg.seq,)))
        if msg.type == m.HELLO:
            self._on_hello(msg)
            return
        if msg.type == m.HEARTBEAT:
            return
        if msg.type == m.BUTTON:
            counter = msg.fields[2]
            if counter == self._last_button:
                self.duplicates_dropped += 1
                return
            self._last_button = counter
        if msg.type == m.ERROR:
            log.warning("MCU reports error %d: %s", msg.fields[0], msg.text)
        if self.connected:
            self.on_event(msg)

    def _on_hello(self, msg: Message) -> None:
        protocol, major, minor, reset = msg.fields
        if protocol != m.PROTOCOL_VERSION:
            self.last_error = (
                f"MCU firmware {major}.{minor} speaks protocol {protocol}, this host speaks "
                f"{m.PROTOCOL_VERSION}: reflash the board with `uscal mcu flash`"
            )
            log.error("%s", self.last_error)
            self._lost.set()
            return
        self.hello = msg
        self._last_button = None
        reset_name = m.RESET_NAMES[reset] if reset < len(m.RESET_NAMES) else str(reset)
        log.info("MCU firmware %d.%d up (reset: %s)", major, minor, reset_name)
        if not self._connected.is_set():
            self._connected.set()
            self.last_error = ""
            self.on_event(LinkState(True, f"firmware {major}.{minor}, reset {reset_name}"))
