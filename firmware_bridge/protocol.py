"""Host side of the wire format: typed messages and their encoding.

Framing uses the `cobs` package and `binascii.crc_hqx` (inverted: CRC-16/GENIBUS); the firmware
has its own MicroPython implementation, and the tests check both against the same vectors.
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass

from cobs import cobs

from uscal.firmware_bridge.firmware import messages as m


class ProtocolError(ValueError):
    """A frame that decoded but does not make a valid message."""


def crc16(payload: bytes) -> int:
    """CRC-16/GENIBUS: CCITT-FALSE (what crc_hqx computes from 0xFFFF) inverted."""
    return binascii.crc_hqx(payload, 0xFFFF) ^ 0xFFFF


def encode_frame(payload: bytes) -> bytes:
    crc = crc16(payload)
    return bytes(cobs.encode(payload + crc.to_bytes(2, "big"))) + b"\x00"


def decode_block(block: bytes) -> bytes | None:
    """Payload of one block between delimiters, or None when COBS or the CRC is bad."""
    try:
        raw = cobs.decode(block)
    except cobs.DecodeError:
        return None
    if len(raw) < 4:  # type, seq, crc
        return None
    payload, crc = raw[:-2], int.from_bytes(raw[-2:], "big")
    return payload if crc16(payload) == crc else None


class FrameDecoder:
    """Turns a byte stream into good payloads; counts and drops everything else."""

    MAX_BLOCK = 300  # longer than any valid frame

    def __init__(self) -> None:
        self._buffer = bytearray()
        self._overflow = False
        self.bad_frames = 0

    def feed(self, data: bytes) -> list[bytes]:
        out: list[bytes] = []
        start = 0
        while True:
            end = data.find(b"\x00", start)
            if end < 0:
                self._append(data[start:])
                return out
            self._append(data[start:end])
            if self._overflow:
                self.bad_frames += 1
            elif self._buffer:
                payload = decode_block(bytes(self._buffer))
                if payload is None:
                    self.bad_frames += 1
                else:
                    out.append(payload)
            self._buffer.clear()
            self._overflow = False
            start = end + 1

    def _append(self, chunk: bytes) -> None:
        if self._overflow:
            return
        if len(self._buffer) + len(chunk) > self.MAX_BLOCK:
            self._overflow = True
            self._buffer.clear()
        else:
            self._buffer += chunk


@dataclass(frozen=True)
class Message:
    """A decoded payload: its type, sequence number and unpacked body fields."""

    type: int
    seq: int
    fields: tuple[int, ...] = ()
    text: str = ""

    @property
    def name(self) -> str:
        return TYPE_NAMES.get(self.type, f"0x{self.type:02x}")


TYPE_NAMES = {
    m.HELLO: "hello",
    m.HOST_HELLO: "host_hello",
    m.HEARTBEAT: "heartbeat",
    m.ACK: "ack",
    m.BUTTON: "button",
    m.BRACKET: "bracket",
    m.LEVEL: "level",
    m.PUMP_STATE: "pump_state",
    m.ERROR: "error",
    m.PUMP: "pump",
    m.LED: "led",
    m.REQUEST_STATE: "request_state",
    m.SERVICE: "service",
}

_ENUMS: dict[str, tuple[str, ...] | dict[int, str]] = {
    "button": m.BUTTON_NAMES,
    "press": m.PRESS_NAMES,
    "level": m.LEVEL_NAMES,
    "pump": m.PUMP_NAMES,
    "reason": m.PUMP_REASON_NAMES,
    "pattern": m.LED_NAMES,
    "reset": m.RESET_NAMES,
}
FIELD_NAMES: dict[int, tuple[str, ...]] = {
    m.HELLO: ("protocol", "fw_major", "fw_minor", "reset"),
    m.HOST_HELLO: ("protocol",),
    m.HEARTBEAT: ("uptime_ms", "pump"),
    m.ACK: ("acked_seq",),
    m.BUTTON: ("button", "press", "counter"),
    m.BRACKET: ("camera_hole", "probe_hole"),
    m.LEVEL: ("level",),
    m.PUMP_STATE: ("pump", "reason"),
    m.ERROR: ("code",),
    m.PUMP: ("pump",),
    m.LED: ("pattern",),
    m.REQUEST_STATE: (),
    m.SERVICE: (),
}


def describe(msg: Message) -> str:
    """One readable line: `button seq 5 button=capture press=short counter=3`."""
    parts = [msg.name, f"seq {msg.seq}"]
    for name, value in zip(FIELD_NAMES.get(msg.type, ()), msg.fields, strict=False):
        names = _ENUMS.get(name)
        if isinstance(names, dict):
            shown = names.get(value, str(value))
        elif names is not None and value < len(names):
            shown = names[value]
        elif name.endswith("_hole") and value == m.HOLE_NONE:
            shown = "none"
        else:
            shown = str(value)
        parts.append(f"{name}={shown}")
    if msg.text:
        parts.append(repr(msg.text))
    return " ".join(parts)


def encode_message(msg: Message) -> bytes:
    """The payload of a message (without framing)."""
    head = bytes([msg.type & 0xFF, msg.seq & 0xFF])
    if msg.type == m.ERROR:
        return head + bytes([msg.fields[0]]) + msg.text.encode()[:200]
    fmt = m.BODY_FORMATS.get(msg.type)
    if fmt is None:
        raise ProtocolError(f"unknown message type 0x{msg.type:02x}")
    return head + (struct.pack(fmt, *msg.fields) if fmt else b"")


def decode_message(payload: bytes) -> Message:
    """A Message from a payload; ProtocolError says what is wrong with it."""
    if len(payload) < 2:
        raise ProtocolError(f"payload of {len(payload)} bytes is shorter than its header")
    kind, seq, body = payload[0], payload[1], payload[2:]
    if kind == m.ERROR:
        if len(body) < m.ERROR_MIN_BODY:
            raise ProtocolError("error message without a code")
        return Message(kind, seq, (body[0],), body[1:].decode("utf-8", "replace"))
    fmt = m.BODY_FORMATS.get(kind)
    if fmt is None:
        raise ProtocolError(f"unknown message type 0x{kind:02x}")
    size = struct.calcsize(fmt) if fmt else 0
    if len(body) != size:
        raise ProtocolError(
            f"{TYPE_NAMES.get(kind, kind)} body has {len(body)} bytes, expected {size}"
        )
    return Message(kind, seq, tuple(struct.unpack(fmt, body)) if fmt else ())
