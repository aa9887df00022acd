"""Wire format: shared vectors, round trips, and a decoder that survives any byte stream."""

from __future__ import annotations

import contextlib
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uscal.firmware_bridge import protocol
from uscal.firmware_bridge.firmware import framing
from uscal.firmware_bridge.firmware import messages as m
from uscal.firmware_bridge.protocol import FrameDecoder, Message, ProtocolError

# Reference vectors (payload, frame on the wire), checked by hand: COBS blocks and
# CRC-16/GENIBUS, i.e. binascii.crc_hqx(payload, 0xFFFF) ^ 0xFFFF (0xef60 -> 0x109f).
VECTORS = [
    (b"\x10\x01\x01\x01\x00\x01", bytes.fromhex("05100101010401109f00")),
    (b"\x03\x07\x00\x00\x01\xf4\x00", bytes.fromhex("030307010301f403f6c700")),
]


def test_crc_check_value() -> None:
    # The catalogue's check value of CRC-16/GENIBUS, on both sides.
    assert framing.crc16(b"123456789") == protocol.crc16(b"123456789") == 0xD64E


@given(st.binary(max_size=300))
def test_firmware_crc_matches_the_host_crc(data: bytes) -> None:
    assert framing.crc16(data) == protocol.crc16(data)


@pytest.mark.parametrize("msg_index", range(8))
def test_a_trailing_zero_byte_does_not_pass_the_crc(msg_index: int) -> None:
    # COBS 0x01 before the delimiter decodes to one extra trailing zero: with a plain
    # CCITT-FALSE CRC (no final inversion) such a frame would still check.
    from uscal.firmware_bridge.fuzz import SEED_MESSAGES

    frame = protocol.encode_frame(protocol.encode_message(SEED_MESSAGES[msg_index]))
    assert FrameDecoder().feed(frame[:-1] + b"\x01\x00") == []


@pytest.mark.parametrize(("payload", "frame"), VECTORS)
def test_reference_vectors_on_both_sides(payload: bytes, frame: bytes) -> None:
    assert framing.encode_frame(payload) == frame
    assert protocol.encode_frame(payload) == frame
    assert FrameDecoder().feed(frame) == [payload]
    assert framing.FrameReader().feed(frame) == [payload]


EXAMPLES = [
    Message(m.HELLO, 1, (1, 0, 1, m.RESET_WATCHDOG)),
    Message(m.HOST_HELLO, 2, (1,)),
    Message(m.HEARTBEAT, 3, (123456, 1)),
    Message(m.ACK, 4, (3,)),
    Message(m.BUTTON, 5, (m.BUTTON_CAPTURE, m.PRESS_LONG, 65535)),
    Message(m.BRACKET, 6, (2, m.HOLE_NONE)),
    Message(m.LEVEL, 7, (m.LEVEL_FULL,)),
    Message(m.PUMP_STATE, 8, (m.PUMP_STOP, m.PUMP_REASON_HOST_SILENT)),
    Message(m.ERROR, 9, (m.ERR_BAD_BODY,), "bad body for type 32"),
    Message(m.PUMP, 10, (m.PUMP_DRAIN,)),
    Message(m.LED, 11, (m.LED_DONE,)),
    Message(m.REQUEST_STATE, 12, ()),
]


@pytest.mark.parametrize("msg", EXAMPLES, ids=lambda msg: msg.name)
def test_every_message_round_trips(msg: Message) -> None:
    frame = protocol.encode_frame(protocol.encode_message(msg))
    (payload,) = FrameDecoder().feed(frame)
    assert protocol.decode_message(payload) == msg
    assert framing.FrameReader().feed(frame) == [payload]


def test_decode_refuses_wrong_body_and_unknown_type() -> None:
    with pytest.raises(ProtocolError, match="button body has 1 bytes, expected 4"):
        protocol.decode_message(bytes([m.BUTTON, 0, 1]))
    with pytest.raises(ProtocolError, match="unknown message type 0x7e"):
        protocol.decode_message(bytes([0x7E, 0]))


@given(st.binary(max_size=300))
def test_cobs_of_firmware_matches_the_cobs_package(data: bytes) -> None:
    from cobs import cobs

    assert framing.cobs_encode(data) == cobs.encode(data)
    assert framing.cobs_decode(cobs.encode(data)) == data


@settings(max_examples=300)
@given(st.binary(max_size=2000))
def test_random_streams_never_crash_or_yield_bad_crc(data: bytes) -> None:
    for payload in FrameDecoder().feed(data) + framing.FrameReader().feed(data):
        # Anything that comes out must carry a CRC that checks.
        assert protocol.decode_block(protocol.encode_frame(payload)[:-1]) == payload
        with contextlib.suppress(ProtocolError):
            protocol.decode_message(payload)


@settings(max_examples=300)
@given(st.sampled_from(EXAMPLES), st.integers(0, 2**32 - 1))
def test_mutated_frames_are_dropped_and_counted(msg: Message, seed: int) -> None:
    rng = random.Random(seed)
    frame = bytearray(protocol.encode_frame(protocol.encode_message(msg)))
    i = rng.randrange(len(frame) - 1)
    frame[i] ^= 1 << rng.randrange(8)
    dec = FrameDecoder()
    out = dec.feed(bytes(frame))
    good = protocol.encode_message(msg)
    assert good not in out  # CRC-16 catches every single-bit error
    assert dec.bad_frames + len(out) >= 1
    # The stream resynchronises: the next good frame comes through.
    assert dec.feed(protocol.encode_frame(good)) == [good]


def test_overlong_garbage_is_dropped_then_resynchronised() -> None:
    dec = FrameDecoder()
    payload = protocol.encode_message(EXAMPLES[4])
    assert dec.feed(b"\xff" * 5000 + b"\x00" + protocol.encode_frame(payload)) == [payload]
    assert dec.bad_frames == 1
