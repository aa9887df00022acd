"""Link framing shared by the firmware and the test vectors: COBS + CRC-16/GENIBUS.

A frame on the wire is COBS(payload + crc16_be(payload)) followed by one 0x00 delimiter.
CRC-16/GENIBUS is CRC-16/CCITT-FALSE with the result inverted (xorout 0xFFFF): without the
inversion a frame that gains a 0x01 just before its delimiter (COBS for one trailing zero
byte) would still check, as `uscal bench fuzz` found.
MicroPython-compatible: no typing, no dataclasses, only bytes/bytearray.
"""

MAX_PAYLOAD = 250


def crc16(data):
    """CRC-16/GENIBUS (poly 0x1021, init 0xFFFF, xorout 0xFFFF); of b'123456789': 0xD64E."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            if crc & 0x8000:
                crc = ((crc << 1) ^ 0x1021) & 0xFFFF
            else:
                crc = (crc << 1) & 0xFFFF
    return crc ^ 0xFFFF


def cobs_encode(data):
    out = bytearray()
    code_index = 0
    out.append(0)
    code = 1
    for byte in data:
        if byte == 0:
            out[code_index] = code
            code_index = len(out)
            out.append(0)
            code = 1
        else:
            out.append(byte)
            code += 1
            if code == 0xFF:
                out[code_index] = code
                code_index = len(out)
                out.append(0)
                code = 1
    out[code_index] = code
    return bytes(out)


def cobs_decode(data):
    """Decode one COBS block (without delimiter); returns None if it is malformed."""
    out = bytearray()
    i = 0
    n = len(data)
    while i < n:
        code = data[i]
        end = i + code
        if code == 0 or end > n:
            return None
        for j in range(i + 1, end):
            if data[j] == 0:
                return None
            out.append(data[j])
        i = end
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)


def encode_frame(payload):
    crc = crc16(payload)
    return cobs_encode(bytes(payload) + bytes([crc >> 8, crc & 0xFF])) + b"\x00"


def check_frame(block):
    """Payload of one received block (delimiter stripped), or None if COBS or CRC is bad."""
    raw = cobs_decode(block)
    if raw is None or len(raw) < 3:
        return None
    payload, crc = raw[:-2], (raw[-2] << 8) | raw[-1]
    if crc16(payload) != crc:
        return None
    return payload


class FrameReader:
    """Accumulates bytes and returns payloads; garbage is dropped at the next delimiter."""

    def __init__(self):
        self.buffer = bytearray()
        self.bad_frames = 0
        self.overflow = False

    def feed(self, data):
        payloads = []
        for byte in data:
            if byte == 0:
                if self.overflow:
                    self.bad_frames += 1
                elif self.buffer:
                    payload = check_frame(bytes(self.buffer))
                    if payload is None:
                        self.bad_frames += 1
                    else:
                        payloads.append(payload)
                self.buffer = bytearray()
                self.overflow = False
            elif len(self.buffer) < MAX_PAYLOAD + 8:
                self.buffer.append(byte)
            else:
                self.overflow = True
        return payloads
