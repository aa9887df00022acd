"""Board entry point (MicroPython on RP2040): the real HAL, the watchdog, the main loop.

The link is binary on USB CDC, so Ctrl-C (0x03, which COBS frames contain) is switched off
as a keyboard interrupt, and the REPL is not reachable while the firmware runs. Service mode
opens it for flashing: hold ABORT while plugging the board in, or send SERVICE (what
`uscal mcu flash` does), which leaves a `service` marker file and resets.
"""

import os
import sys
import time

import machine
import messages as m
import micropython
import pins
from app import Firmware

SERVICE_MARKER = "service"


class BoardHal:
    def __init__(self):
        self.buttons = [
            machine.Pin(p, machine.Pin.IN, machine.Pin.PULL_UP) for p in pins.BUTTON_PINS
        ]
        self.holes = (
            [machine.Pin(p, machine.Pin.IN, machine.Pin.PULL_UP) for p in pins.CAMERA_HOLE_PINS],
            [machine.Pin(p, machine.Pin.IN, machine.Pin.PULL_UP) for p in pins.PROBE_HOLE_PINS],
        )
        self.level_low = machine.Pin(pins.LEVEL_LOW_PIN, machine.Pin.IN, machine.Pin.PULL_UP)
        self.level_high = machine.Pin(pins.LEVEL_HIGH_PIN, machine.Pin.IN, machine.Pin.PULL_UP)
        self.fill = machine.Pin(pins.PUMP_FILL_PIN, machine.Pin.OUT, value=0)
        self.drain = machine.Pin(pins.PUMP_DRAIN_PIN, machine.Pin.OUT, value=0)
        self.led = machine.Pin(pins.LED_PIN, machine.Pin.OUT, value=0)
        self.pattern = m.LED_IDLE
        self.wdt = machine.WDT(timeout=pins.WATCHDOG_MS)
        self.poller = None
        try:
            import select

            self.poller = select.poll()
            self.poller.register(sys.stdin, select.POLLIN)
        except ImportError:
            pass

    def ticks_ms(self):
        return time.ticks_ms() & 0x3FFFFFFF

    def button_pressed(self, i):
        return self.buttons[i].value() == 0

    def hole_pins(self, bracket):
        return [p.value() == 0 for p in self.holes[bracket]]

    def level_switches(self):
        return self.level_low.value() == 0, self.level_high.value() == 0

    def set_pump(self, cmd):
        self.fill.value(0)
        self.drain.value(0)
        if cmd == m.PUMP_FILL:
            self.fill.value(1)
        elif cmd == m.PUMP_DRAIN:
            self.drain.value(1)

    def set_led(self, pattern):
        self.pattern = pattern  # kept for a look from the REPL; led_pin does the blinking

    def led_pin(self, on):
        self.led.value(1 if on else 0)

    def read(self):
        out = b""
        while self.poller is not None and self.poller.poll(0):
            chunk = sys.stdin.buffer.read(1)
            if not chunk:
                break
            out += chunk
            if len(out) >= 64:
                break
        return out

    def write(self, data):
        sys.stdout.buffer.write(data)

    def feed_watchdog(self):
        self.wdt.feed()

    def reset_reason(self):
        cause = machine.reset_cause()
        if cause == machine.WDT_RESET:
            return m.RESET_WATCHDOG
        if cause == machine.PWRON_RESET:
            return m.RESET_POWER_ON
        return m.RESET_SOFT


def service_mode():
    """True (and the marker consumed) when the board should stay in the REPL."""
    abort = machine.Pin(pins.BUTTON_PINS[m.BUTTON_ABORT], machine.Pin.IN, machine.Pin.PULL_UP)
    try:
        os.remove(SERVICE_MARKER)
        return True
    except OSError:
        return abort.value() == 0


def run():
    if service_mode():
        print("uscal firmware: service mode, REPL open (replug to run the firmware)")
        return
    micropython.kbd_intr(-1)
    hal = BoardHal()
    firmware = Firmware(hal)
    while not firmware.service_requested:
        firmware.poll()
        time.sleep_ms(1)
    with open(SERVICE_MARKER, "w") as marker:
        marker.write("1")
    time.sleep_ms(50)  # let the ACK leave
    machine.reset()


run()
