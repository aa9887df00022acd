"""The simulated rig's console port: a pseudo-terminal with a stable name.

The daemon serves the master end; a person (or a test) opens `path` with picocom or screen,
as they would the board's USB gadget serial port. The sim keeps the slave open itself, so
output waits in the terminal's buffer while nobody is connected.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import tty
from pathlib import Path


class PtyPort:
    """The console's side of the pty (a dup of the master end), as a Port."""

    def __init__(self, fd: int) -> None:
        self.fd = fd

    def fileno(self) -> int:
        return self.fd

    def read(self, size: int) -> bytes:
        return os.read(self.fd, size)

    def write(self, data: bytes) -> int:
        return os.write(self.fd, data)

    def close(self) -> None:
        with contextlib.suppress(OSError):
            os.close(self.fd)


class ConsolePty:
    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        flags = fcntl.fcntl(self.master, fcntl.F_GETFL)
        fcntl.fcntl(self.master, fcntl.F_SETFL, flags | os.O_NONBLOCK)
        tmp = self.path.with_name(self.path.name + ".new")
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        tmp.symlink_to(os.ttyname(self.slave))
        tmp.replace(self.path)

    def open_port(self) -> PtyPort:
        return PtyPort(os.dup(self.master))

    def close(self) -> None:
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()
        for fd in (self.master, self.slave):
            with contextlib.suppress(OSError):
                os.close(fd)
