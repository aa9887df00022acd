"""Status LED patterns: what the one LED on the rig board does for each LED command.

A pattern is a 16-step bit mask played at 125 ms per step (a 2 s cycle, bit 0 first), so
the board, the simulator and PROTOCOL.md share one table. MicroPython-compatible.
"""

try:
    from uscal.firmware_bridge.firmware import messages as m
except ImportError:  # on the board the modules sit flat in the filesystem
    import messages as m

STEP_MS = 125
STEPS = 16

MASKS = {
    m.LED_OFF: 0x0000,  # off
    m.LED_IDLE: 0x0001,  # a blip every 2 s: alive, no session running
    m.LED_BUSY: 0x5555,  # 4 Hz blink: draining, capturing or solving; hands off
    m.LED_OK: 0xFFFF,  # steady on: pair stored, set the next needle position
    m.LED_ERROR: 0x0505,  # double flash every second: rejected, read the reason
    m.LED_FAULT: 0x00FF,  # 1 s on, 1 s off: hardware fault, see `hw` on the console
    m.LED_DONE: 0x3F3F,  # long on, short off: calibration published
}


def is_on(pattern, elapsed_ms):
    """Whether the LED is lit `elapsed_ms` after start-up under `pattern`."""
    mask = MASKS.get(pattern, MASKS[m.LED_FAULT])
    return (mask >> ((elapsed_ms // STEP_MS) % STEPS)) & 1 == 1
