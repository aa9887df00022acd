"""The firmware's own logic on a hand-clocked HAL: LED patterns, and a stateful model test.

The stateful test lets hypothesis press buttons, corrupt and drop traffic in both directions,
send pump commands and let the host fall silent, against a host that acknowledges and
de-duplicates like `McuLink`. It checks that the pump never runs more than the silence limit
after the host's last word, and that once the line is clean every press arrives exactly once
and in order.
"""

from __future__ import annotations

import random

from hypothesis import settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, invariant, precondition, rule

from uscal.firmware_bridge import protocol
from uscal.firmware_bridge.firmware import app, led
from uscal.firmware_bridge.firmware import messages as m
from uscal.firmware_bridge.protocol import FrameDecoder, Message
from uscal.firmware_bridge.sim.mcu import VirtualHal
from uscal.firmware_bridge.sim.physics import Sink

POLL_MS = 10


class ClockedHal(VirtualHal):
    """VirtualHal with a clock the test moves and in-memory serial buffers."""

    def __init__(self, sink: Sink | None = None) -> None:
        super().__init__(sink or Sink(fill_s=0.0))
        self.t = 0
        self.to_host = bytearray()
        self.to_mcu = bytearray()

    def ticks_ms(self) -> int:
        return self.t & 0x3FFFFFFF

    def read(self) -> bytes:
        data, self.to_mcu[:] = bytes(self.to_mcu), b""
        return data

    def write(self, data: bytes) -> None:
        self.to_host += data


def _send(hal: ClockedHal, msg: Message) -> None:
    hal.to_mcu += protocol.encode_frame(protocol.encode_message(msg))


def _run(hal: ClockedHal, fw: app.Firmware, ms: int) -> None:
    for _ in range(ms // POLL_MS):
        hal.t += POLL_MS
        fw.poll()


def test_led_patterns_blink_as_the_table_says() -> None:
    hal = ClockedHal()
    fw = app.Firmware(hal)
    for pattern, toggles_per_cycle in ((m.LED_BUSY, 16), (m.LED_OK, 0), (m.LED_FAULT, 2)):
        _send(hal, Message(m.LED, pattern + 1, (pattern,)))
        _run(hal, fw, 2 * led.STEP_MS * led.STEPS)  # settle, then count one full cycle
        before = hal.led_toggles
        _run(hal, fw, led.STEP_MS * led.STEPS)
        assert hal.led_toggles - before == toggles_per_cycle, m.LED_NAMES[pattern]
    assert hal.led_lit  # fault is lit for the first half of its cycle
    assert hal.led_history[-1] == m.LED_FAULT


def test_an_unknown_led_pattern_shows_as_fault() -> None:
    assert [led.is_on(99, t) for t in range(0, 2000, 125)] == [
        led.is_on(m.LED_FAULT, t) for t in range(0, 2000, 125)
    ]


class LinkModel(RuleBasedStateMachine):
    def __init__(self) -> None:
        super().__init__()
        self.hal = ClockedHal()
        self.fw = app.Firmware(self.hal)
        self.decoder = FrameDecoder()
        self.rng = random.Random(0)
        self.host_seq = 0
        self.last_counter: int | None = None
        self.delivered: list[int] = []
        self.pressed: list[int] = []
        self.host_last_word = self.hal.t
        self.pump_since_word: int | None = None
        self.noisy = False
        self.silent = False
        self.host_says(Message(m.HOST_HELLO, 0, (m.PROTOCOL_VERSION,)))

    # -- the host ---------------------------------------------------------------------------
    def host_says(self, msg: Message) -> None:
        frame = bytearray(protocol.encode_frame(protocol.encode_message(msg)))
        if self.noisy and self.rng.random() < 0.3:
            frame[self.rng.randrange(len(frame) - 1)] ^= 0x10  # the MCU must drop it
        self.hal.to_mcu += frame
        self.host_last_word = self.hal.t

    def host_reads(self) -> None:
        data = bytearray(self.hal.to_host)
        self.hal.to_host.clear()
        if self.noisy and data and self.rng.random() < 0.5:
            data[self.rng.randrange(len(data))] ^= 1 << self.rng.randrange(8)
        for payload in self.decoder.feed(bytes(data)):
            msg = protocol.decode_message(payload)
            if msg.type in m.RELIABLE and not self.silent:
                self.host_seq = (self.host_seq + 1) & 0xFF
                self.host_says(Message(m.ACK, self.host_seq, (msg.seq,)))
            if msg.type == m.BUTTON and msg.fields[2] != self.last_counter:
                self.last_counter = msg.fields[2]
                self.delivered.append(msg.fields[0])

    def advance(self, ms: int) -> None:
        for _ in range(ms // POLL_MS):
            self.hal.t += POLL_MS
            if not self.silent and self.hal.t % 500 < POLL_MS:
                self.host_seq = (self.host_seq + 1) & 0xFF
                self.host_says(Message(m.HEARTBEAT, self.host_seq, (0, 0)))
            self.fw.poll()
            self.host_reads()
            self.check_pump_safety()

    def check_pump_safety(self) -> None:
        if self.hal.pump != m.PUMP_STOP:
            silent_ms = self.hal.t - self.host_last_word
            assert silent_ms <= app.HOST_SILENT_MS + 2 * POLL_MS, f"pump on {silent_ms} ms"

    # -- rules ------------------------------------------------------------------------------
    @rule(button=st.sampled_from([m.BUTTON_CALIBRATE, m.BUTTON_CAPTURE, m.BUTTON_ABORT]))
    @precondition(lambda self: len(self.fw.outbox) < app.OUTBOX_MAX - 1)  # no overflow here
    def press(self, button: int) -> None:
        self.hal.buttons[button] = True
        self.advance(60)
        self.hal.buttons[button] = False
        self.advance(30)
        self.pressed.append(button)

    @rule(cmd=st.sampled_from([m.PUMP_FILL, m.PUMP_DRAIN, m.PUMP_STOP]))
    @precondition(lambda self: not self.silent)
    def pump(self, cmd: int) -> None:
        self.host_seq = (self.host_seq + 1) & 0xFF
        self.host_says(Message(m.PUMP, self.host_seq, (cmd,)))
        self.advance(20)

    @rule(ms=st.integers(10, 4000))
    def wait(self, ms: int) -> None:
        self.advance(ms)

    @rule(noisy=st.booleans())
    def line(self, noisy: bool) -> None:
        self.noisy = noisy

    @rule(silent=st.booleans())
    def host_silence(self, silent: bool) -> None:
        self.silent = silent

    @invariant()
    def presses_arrive_once_in_order_on_a_clean_line(self) -> None:
        if self.noisy or self.silent:
            return
        self.advance(1000)  # retransmissions every 150 ms catch up on a clean line
        assert self.delivered == self.pressed
        assert self.fw.in_flight is None and not self.fw.outbox


TestLinkModel = LinkModel.TestCase
TestLinkModel.settings = settings(max_examples=60, stateful_step_count=25, deadline=None)


def test_service_command_is_acknowledged_and_stops_the_pump() -> None:
    hal = ClockedHal(Sink(fill_s=60.0, level=0.5))  # water in the sink: draining goes on
    fw = app.Firmware(hal)
    _send(hal, Message(m.HOST_HELLO, 1, (m.PROTOCOL_VERSION,)))
    _send(hal, Message(m.PUMP, 2, (m.PUMP_DRAIN,)))
    _run(hal, fw, 50)
    assert hal.pump == m.PUMP_DRAIN and not fw.service_requested
    hal.to_host.clear()
    _send(hal, Message(m.SERVICE, 3, ()))
    _run(hal, fw, 20)
    replies = [protocol.decode_message(p) for p in FrameDecoder().feed(bytes(hal.to_host))]
    assert Message(m.ACK, replies[0].seq, (3,)) in replies
    assert fw.service_requested and hal.pump == m.PUMP_STOP
