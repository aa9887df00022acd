"""Mutation fuzzing of the host's frame decoder (`uscal bench fuzz`).

Valid frames of every message type are mutated (bit flips, byte changes, inserted and
deleted bytes, truncation, splices, stray delimiters, pure noise) and fed as one stream
through `FrameDecoder` and `decode_message`, as the link does. Counts crashes (any exception
other than ProtocolError), frames dropped, and mutated frames whose CRC still checked.
"""

from __future__ import annotations

import random
import time
import traceback
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

from uscal.firmware_bridge.firmware import messages as m
from uscal.firmware_bridge.protocol import (
    FrameDecoder,
    Message,
    ProtocolError,
    decode_message,
    encode_frame,
    encode_message,
)

SEED_MESSAGES = [
    Message(m.HELLO, 1, (m.PROTOCOL_VERSION, 0, 1, m.RESET_POWER_ON)),
    Message(m.HEARTBEAT, 2, (123456, m.PUMP_STOP)),
    Message(m.ACK, 3, (2,)),
    Message(m.BUTTON, 4, (m.BUTTON_CAPTURE, m.PRESS_SHORT, 17)),
    Message(m.BRACKET, 5, (2, 3)),
    Message(m.LEVEL, 6, (m.LEVEL_PARTIAL,)),
    Message(m.PUMP_STATE, 7, (m.PUMP_DRAIN, m.PUMP_REASON_COMMAND)),
    Message(m.ERROR, 8, (m.ERR_BAD_BODY,), "bad body for type 32"),
]


def _flip_bits(rng: random.Random, f: bytearray) -> bytearray:
    for _ in range(rng.randint(1, 4)):
        f[rng.randrange(len(f))] ^= 1 << rng.randrange(8)
    return f


def _set_byte(rng: random.Random, f: bytearray) -> bytearray:
    f[rng.randrange(len(f))] = rng.randrange(256)
    return f


def _insert(rng: random.Random, f: bytearray) -> bytearray:
    f.insert(rng.randrange(len(f) + 1), rng.randrange(256))
    return f


def _delete(rng: random.Random, f: bytearray) -> bytearray:
    del f[rng.randrange(len(f))]
    return f


def _truncate(rng: random.Random, f: bytearray) -> bytearray:
    return f[: rng.randrange(len(f))]


def _splice(rng: random.Random, f: bytearray) -> bytearray:
    other = _frames[rng.randrange(len(_frames))]
    return f[: rng.randrange(len(f))] + other[rng.randrange(len(other)) :]


def _noise(rng: random.Random, f: bytearray) -> bytearray:
    return bytearray(rng.randbytes(rng.randint(1, 64)))


def _long_run(rng: random.Random, f: bytearray) -> bytearray:
    return bytearray(b"\xff" * rng.randint(250, 600)) + f


MUTATIONS: list[Callable[[random.Random, bytearray], bytearray]] = [
    _flip_bits,
    _set_byte,
    _insert,
    _delete,
    _truncate,
    _splice,
    _noise,
    _long_run,
]
_frames = [bytearray(encode_frame(encode_message(msg))) for msg in SEED_MESSAGES]


@dataclass
class FuzzResult:
    frames: int
    seed: int
    seconds: float = 0.0
    frames_per_s: float = 0.0
    crashes: int = 0
    first_crash: str = ""
    bad_frames: int = 0
    payloads: int = 0
    messages: int = 0
    protocol_errors: int = 0
    unchanged_passed: int = 0
    mutated_passed_crc: int = 0
    passed_crc_by_mutation: dict[str, int] = field(default_factory=dict)
    mutation_counts: dict[str, int] = field(default_factory=dict)

    def to_dict(self) -> dict[str, object]:
        return asdict(self)


def fuzz_decoder(frames: int, seed: int = 1) -> FuzzResult:
    """Feed `frames` mutated frames through one decoder, as one stream."""
    rng = random.Random(seed)
    result = FuzzResult(frames=frames, seed=seed)
    originals = {bytes(f[:-1]) for f in _frames}
    names = [fn.__name__.lstrip("_") for fn in MUTATIONS]
    counts = dict.fromkeys(names, 0)
    passed = dict.fromkeys(names, 0)
    decoder = FrameDecoder()
    t0 = time.perf_counter()
    for _ in range(frames):
        frame = bytearray(_frames[rng.randrange(len(_frames))])
        index = rng.randrange(len(MUTATIONS))
        mutate = MUTATIONS[index]
        counts[names[index]] += 1
        data = bytes(mutate(rng, frame)) if frame else b""
        try:
            payloads = decoder.feed(data)
            for payload in payloads:
                result.payloads += 1
                if encode_frame(payload)[:-1] in originals:
                    result.unchanged_passed += 1  # the mutation missed, or a splice rejoined
                else:
                    result.mutated_passed_crc += 1
                    passed[names[index]] += 1
                try:
                    decode_message(payload)
                    result.messages += 1
                except ProtocolError:
                    result.protocol_errors += 1
        except Exception:
            result.crashes += 1
            if not result.first_crash:
                result.first_crash = traceback.format_exc()
            decoder = FrameDecoder()
    result.seconds = time.perf_counter() - t0
    result.frames_per_s = frames / result.seconds if result.seconds else 0.0
    result.bad_frames = decoder.bad_frames
    result.mutation_counts = counts
    result.passed_crc_by_mutation = passed
    return result
