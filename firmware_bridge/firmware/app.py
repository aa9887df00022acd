"""The firmware's logic: debounced inputs, events to the host, pump safety, LED.

`Firmware.poll()` runs one non-blocking step; `main.py` calls it in a loop on the board and
the simulator calls it on a virtual HAL. The HAL provides ticks_ms, button_pressed(i),
hole_pins(bracket), level_switches(), set_pump(cmd), set_led(pattern) (the pattern changed),
led_pin(on) (the LED's level, blinking per led.py), read(), write(data), feed_watchdog() and
reset_reason(). MicroPython-compatible.
"""

import struct

try:
    from uscal.firmware_bridge.firmware import framing, led
    from uscal.firmware_bridge.firmware import messages as m
except ImportError:  # on the board the modules sit flat in the filesystem
    import framing
    import led
    import messages as m

DEBOUNCE_MS = 20
HOLE_SETTLE_MS = 50
LONG_PRESS_MS = 800
VERY_LONG_PRESS_MS = 3000
HEARTBEAT_MS = 500
RETRANSMIT_MS = 150
OUTBOX_MAX = 8  # reliable events waiting behind the one in flight
HOST_SILENT_MS = 3000
PUMP_MAX_MS = 120000
DRY_OVERRUN_MS = 1500


def _diff(a, b):
    return (a - b) & 0x3FFFFFFF


class Debounced:
    def __init__(self, value, now):
        self.value = value
        self.candidate = value
        self.since = now

    def update(self, raw, now, settle_ms):
        """True when the debounced value changed."""
        if raw != self.candidate:
            self.candidate = raw
            self.since = now
        elif raw != self.value and _diff(now, self.since) >= settle_ms:
            self.value = raw
            return True
        return False


class Firmware:
    def __init__(self, hal):
        self.hal = hal
        now = hal.ticks_ms()
        self.start = now
        self.now = now
        self.reader = framing.FrameReader()
        self.seq = 0
        # Reliable events go one at a time (a window of one), so the host sees them in order
        # and a retransmission can only repeat the event it saw last.
        self.in_flight = None  # [seq, payload, last_sent_ms]
        self.outbox = []  # (kind, fields) waiting for the one in flight
        self.host_seen = None
        self.last_host_seq = None
        self.last_heartbeat = now
        self.buttons = [Debounced(False, now) for _ in m.BUTTON_NAMES]
        self.pressed_at = [0] * len(m.BUTTON_NAMES)
        self.button_counter = 0
        self.holes = Debounced(self._read_holes(), now)
        self.level = Debounced(self._read_level(), now)
        self.pump = m.PUMP_STOP
        self.pump_since = now
        self.dry_since = None
        self.service_requested = False  # main.py reboots into service mode when set
        self.led = m.LED_IDLE
        self.led_lit = led.is_on(self.led, 0)
        hal.set_pump(m.PUMP_STOP)
        hal.set_led(self.led)
        hal.led_pin(self.led_lit)
        self.send_hello()

    # -- inputs ---------------------------------------------------------------------------
    def _read_holes(self):
        result = []
        for bracket in (0, 1):
            active = [i for i, on in enumerate(self.hal.hole_pins(bracket)) if on]
            result.append(active[0] if len(active) == 1 else m.HOLE_NONE)
        return tuple(result)

    def _read_level(self):
        low, high = self.hal.level_switches()
        if high:
            return m.LEVEL_FULL
        return m.LEVEL_PARTIAL if low else m.LEVEL_DRY

    # -- output ---------------------------------------------------------------------------
    def _next_seq(self):
        self.seq = (self.seq + 1) & 0xFF
        return self.seq

    def send(self, kind, fields=()):
        seq = self._next_seq()
        fmt = m.BODY_FORMATS[kind]
        payload = bytes([kind, seq]) + (struct.pack(fmt, *fields) if fmt else b"")
        self.hal.write(framing.encode_frame(payload))
        return seq, payload

    def send_reliable(self, kind, fields):
        """Queue an event that is repeated until the host acknowledges it."""
        if len(self.outbox) >= OUTBOX_MAX:
            self.outbox.pop(0)  # the host has been away long; the oldest press is stale
            self.send_error(m.ERR_OVERFLOW, "event queue full, oldest event dropped")
        self.outbox.append((kind, fields))
        self._next_reliable()

    def _next_reliable(self):
        if self.in_flight is None and self.outbox:
            kind, fields = self.outbox.pop(0)
            seq, payload = self.send(kind, fields)
            self.in_flight = [seq, payload, self.now]

    def send_error(self, code, text):
        payload = bytes([m.ERROR, self._next_seq(), code]) + text.encode()[:120]
        self.hal.write(framing.encode_frame(payload))

    def send_hello(self):
        major, minor = m.FIRMWARE_VERSION
        self.send(m.HELLO, (m.PROTOCOL_VERSION, major, minor, self.hal.reset_reason()))

    def send_state(self):
        self.send(m.BRACKET, self.holes.value)
        self.send(m.LEVEL, (self.level.value,))
        self.send(m.PUMP_STATE, (self.pump, m.PUMP_REASON_COMMAND))

    def set_pump(self, cmd, reason):
        if cmd != self.pump:
            self.pump = cmd
            self.pump_since = self.now
            self.hal.set_pump(cmd)
            self.send(m.PUMP_STATE, (cmd, reason))

    # -- host messages --------------------------------------------------------------------
    def handle(self, payload):
        if len(payload) < 2:
            self.send_error(m.ERR_BAD_BODY, "short payload")
            return
        kind, seq, body = payload[0], payload[1], payload[2:]
        self.host_seen = self.now
        fmt = m.BODY_FORMATS.get(kind)
        if fmt is None:
            self.send_error(m.ERR_UNKNOWN_TYPE, "unknown type %d" % kind)
            return
        if len(body) != struct.calcsize(fmt):
            self.send_error(m.ERR_BAD_BODY, "bad body for type %d" % kind)
            return
        fields = struct.unpack(fmt, body) if fmt else ()
        if kind == m.ACK:
            if self.in_flight is not None and self.in_flight[0] == fields[0]:
                self.in_flight = None
                self._next_reliable()
            return
        if kind == m.HEARTBEAT:
            return
        if kind == m.HOST_HELLO:
            if fields[0] != m.PROTOCOL_VERSION:
                self.send_error(m.ERR_PROTOCOL, "host speaks protocol %d" % fields[0])
            # A new host session: presses made while no host listened are not replayed.
            self.in_flight = None
            self.outbox = []
            self.send_hello()
            self.send_state()
            return
        if kind in m.RELIABLE:
            self.send(m.ACK, (seq,))
            if seq == self.last_host_seq:
                return  # a retransmission of a command already carried out
            self.last_host_seq = seq
        if kind == m.PUMP:
            if fields[0] > m.PUMP_DRAIN:
                self.send_error(m.ERR_BAD_BODY, "pump command %d" % fields[0])
                self.set_pump(m.PUMP_STOP, m.PUMP_REASON_COMMAND)
            elif fields[0] == m.PUMP_FILL and self.level.value == m.LEVEL_FULL:
                self.send(m.PUMP_STATE, (m.PUMP_STOP, m.PUMP_REASON_FULL))
            else:
                self.dry_since = None
                self.set_pump(fields[0], m.PUMP_REASON_COMMAND)
        elif kind == m.LED:
            self.led = fields[0]
            self.hal.set_led(self.led)
        elif kind == m.REQUEST_STATE:
            self.send_state()
        elif kind == m.SERVICE:
            self.set_pump(m.PUMP_STOP, m.PUMP_REASON_COMMAND)
            self.service_requested = True
        else:
            self.send_error(m.ERR_UNKNOWN_TYPE, "type %d is not for the MCU" % kind)

    # -- one step ---------------------------------------------------------------------------
    def poll(self):
        hal = self.hal
        now = hal.ticks_ms()
        self.now = now
        hal.feed_watchdog()
        data = hal.read()
        if data:
            for payload in self.reader.feed(data):
                self.handle(payload)
        for i, button in enumerate(self.buttons):
            if button.update(bool(hal.button_pressed(i)), now, DEBOUNCE_MS):
                if button.value:
                    self.pressed_at[i] = now
                else:
                    held = _diff(now, self.pressed_at[i])
                    kind = m.PRESS_SHORT
                    if held >= VERY_LONG_PRESS_MS:
                        kind = m.PRESS_VERY_LONG
                    elif held >= LONG_PRESS_MS:
                        kind = m.PRESS_LONG
                    self.button_counter = (self.button_counter + 1) & 0xFFFF
                    self.send_reliable(m.BUTTON, (i, kind, self.button_counter))
        if self.holes.update(self._read_holes(), now, HOLE_SETTLE_MS):
            self.send(m.BRACKET, self.holes.value)
        if self.level.update(self._read_level(), now, DEBOUNCE_MS):
            self.send(m.LEVEL, (self.level.value,))
        self._pump_safety(now)
        entry = self.in_flight
        if entry is not None and _diff(now, entry[2]) >= RETRANSMIT_MS:
            hal.write(framing.encode_frame(entry[1]))
            entry[2] = now
        lit = led.is_on(self.led, _diff(now, self.start))
        if lit != self.led_lit:
            self.led_lit = lit
            hal.led_pin(lit)
        if _diff(now, self.last_heartbeat) >= HEARTBEAT_MS:
            self.last_heartbeat = now
            self.send(m.HEARTBEAT, (_diff(now, self.start), self.pump))

    def _pump_safety(self, now):
        if self.pump == m.PUMP_STOP:
            return
        if self.host_seen is None or _diff(now, self.host_seen) > HOST_SILENT_MS:
            self.set_pump(m.PUMP_STOP, m.PUMP_REASON_HOST_SILENT)
        elif self.pump == m.PUMP_FILL and self.level.value == m.LEVEL_FULL:
            self.set_pump(m.PUMP_STOP, m.PUMP_REASON_FULL)
        elif _diff(now, self.pump_since) > PUMP_MAX_MS:
            self.set_pump(m.PUMP_STOP, m.PUMP_REASON_TIMEOUT)
        elif self.pump == m.PUMP_DRAIN and self.level.value == m.LEVEL_DRY:
            if self.dry_since is None:
                self.dry_since = now
            elif _diff(now, self.dry_since) > DRY_OVERRUN_MS:
                self.set_pump(m.PUMP_STOP, m.PUMP_REASON_DRY)
