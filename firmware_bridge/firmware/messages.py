"""Message types and body layouts of the uscal MCU link (see PROTOCOL.md).

Shared by the firmware and the host: one source of truth for the wire format.
Payload = [type u8][seq u8][body]; bodies are big-endian `struct` layouts.
MicroPython-compatible.
"""

PROTOCOL_VERSION = 1
FIRMWARE_VERSION = (0, 1)

HELLO = 0x01  # mcu -> host: protocol, fw major, fw minor, reset reason
HOST_HELLO = 0x02  # host -> mcu: protocol
HEARTBEAT = 0x03  # both: uptime ms, flags
ACK = 0x04  # both: acknowledged seq
BUTTON = 0x10  # mcu -> host, reliable: button, press kind, counter
BRACKET = 0x11  # mcu -> host: camera hole, probe hole (255 = none or several)
LEVEL = 0x12  # mcu -> host: water level
PUMP_STATE = 0x13  # mcu -> host: pump state, reason
ERROR = 0x1F  # mcu -> host: code, text
PUMP = 0x20  # host -> mcu, reliable: pump command
LED = 0x21  # host -> mcu, reliable: LED pattern
REQUEST_STATE = 0x22  # host -> mcu, reliable: send BRACKET, LEVEL, PUMP_STATE now
SERVICE = 0x23  # host -> mcu, reliable: reboot into service mode (REPL open, for flashing)

BODY_FORMATS = {
    HELLO: ">BBBB",
    HOST_HELLO: ">B",
    HEARTBEAT: ">IB",
    ACK: ">B",
    BUTTON: ">BBH",
    BRACKET: ">BB",
    LEVEL: ">B",
    PUMP_STATE: ">BB",
    PUMP: ">B",
    LED: ">B",
    REQUEST_STATE: "",
    SERVICE: "",
}
ERROR_MIN_BODY = 1  # code u8, then UTF-8 text

RELIABLE = (BUTTON, PUMP, LED, REQUEST_STATE, SERVICE)

BUTTON_CALIBRATE = 0
BUTTON_CAPTURE = 1
BUTTON_ABORT = 2
BUTTON_NAMES = ("calibrate", "capture", "abort")

PRESS_SHORT = 1
PRESS_LONG = 2
PRESS_VERY_LONG = 3
PRESS_NAMES = {PRESS_SHORT: "short", PRESS_LONG: "long", PRESS_VERY_LONG: "very_long"}

LEVEL_DRY = 0
LEVEL_PARTIAL = 1
LEVEL_FULL = 2
LEVEL_NAMES = ("dry", "partial", "full")

PUMP_STOP = 0
PUMP_FILL = 1
PUMP_DRAIN = 2
PUMP_NAMES = ("stop", "fill", "drain")

PUMP_REASON_COMMAND = 0
PUMP_REASON_FULL = 1
PUMP_REASON_DRY = 2
PUMP_REASON_HOST_SILENT = 3
PUMP_REASON_TIMEOUT = 4
PUMP_REASON_NAMES = ("command", "full", "dry", "host_silent", "timeout")

LED_OFF = 0
LED_IDLE = 1
LED_BUSY = 2
LED_OK = 3
LED_ERROR = 4
LED_FAULT = 5
LED_DONE = 6
LED_NAMES = ("off", "idle", "busy", "ok", "error", "fault", "done")

RESET_POWER_ON = 0
RESET_WATCHDOG = 1
RESET_SOFT = 2
RESET_NAMES = ("power_on", "watchdog", "soft")

HOLE_NONE = 255

ERR_BAD_FRAME = 1
ERR_UNKNOWN_TYPE = 2
ERR_BAD_BODY = 3
ERR_PROTOCOL = 4
ERR_OVERFLOW = 5
