"""Line editing for the serial console: bytes from a terminal in, echo and whole lines out.

Printable ASCII is echoed and collected; Backspace/DEL erases, Ctrl-U clears the line,
Ctrl-C cancels it; CR, LF or CRLF ends it; ANSI escape sequences (arrow keys) are skipped.
A line that grew past `max_len`, or that carried non-text bytes, comes out as an error
instead of a command, so junk and binary noise are never executed. With `echo` off (PIN
entry) nothing is echoed.
"""

from __future__ import annotations

from dataclasses import dataclass

MAX_LINE = 200


@dataclass(frozen=True)
class Line:
    text: str


@dataclass(frozen=True)
class LineError:
    message: str


@dataclass(frozen=True)
class Cancelled:
    pass


LineEvent = Line | LineError | Cancelled


class LineEditor:
    def __init__(self, max_len: int = MAX_LINE) -> None:
        self.max_len = max_len
        self.echo = True
        self.buffer = bytearray()
        self._overflow = False
        self._junk = 0
        self._escape = 0  # 0 none, 1 after ESC, 2 inside CSI/SS3
        self._after_cr = False

    def feed(self, data: bytes) -> tuple[bytes, list[LineEvent]]:
        """(bytes to echo to the terminal, finished events)."""
        echo = bytearray()
        events: list[LineEvent] = []
        for byte in data:
            after_cr, self._after_cr = self._after_cr, False
            if self._escape == 1:
                self._escape = 2 if byte in (0x5B, 0x4F) else 0  # '[' or 'O'
                continue
            if self._escape == 2:
                if 0x40 <= byte <= 0x7E:
                    self._escape = 0
                continue
            if byte == 0x1B:
                self._escape = 1
            elif byte in (0x0D, 0x0A):
                if byte == 0x0A and after_cr:
                    continue
                self._after_cr = byte == 0x0D
                echo += b"\r\n"
                events.append(self._finish())
            elif byte == 0x03:
                echo += b"^C\r\n"
                self._clear()
                events.append(Cancelled())
            elif byte in (0x08, 0x7F):
                if self.buffer and not self._overflow:
                    self.buffer.pop()
                    if self.echo:
                        echo += b"\b \b"
            elif byte == 0x15:
                if self.echo:
                    echo += b"\b \b" * len(self.buffer)
                self._clear()
            elif byte == 0x09 or 0x20 <= byte <= 0x7E:
                char = 0x20 if byte == 0x09 else byte
                if len(self.buffer) >= self.max_len:
                    self._overflow = True
                else:
                    self.buffer.append(char)
                    if self.echo:
                        echo.append(char)
            else:
                self._junk += 1
        return bytes(echo), events

    def _finish(self) -> LineEvent:
        text = self.buffer.decode("ascii")
        overflow, junk = self._overflow, self._junk
        self._clear()
        if overflow:
            return LineError(f"line longer than {self.max_len} characters: ignored")
        if junk:
            return LineError(f"{junk} non-text bytes in the line: ignored (check the baud rate)")
        return Line(text.strip())

    def _clear(self) -> None:
        self.buffer.clear()
        self._overflow = False
        self._junk = 0
