"""Pin map of the uscal rig board (Raspberry Pi Pico). The one place that names GPIOs."""

BUTTON_PINS = (2, 3, 4)  # calibrate, capture, abort; active low with pull-ups
CAMERA_HOLE_PINS = (6, 7, 8, 9, 10)  # one reed contact per positioning hole, active low
PROBE_HOLE_PINS = (11, 12, 13, 14, 15)
LEVEL_LOW_PIN = 16  # float switch near the sink floor: wet above ~5 mm, active low
LEVEL_HIGH_PIN = 17  # float switch at the working level: wet when full, active low
PUMP_FILL_PIN = 20  # relay: pump forward (fill)
PUMP_DRAIN_PIN = 21  # relay: pump reverse (drain)
LED_PIN = 25  # on-board LED
WATCHDOG_MS = 2000
