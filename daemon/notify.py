"""systemd integration: READY=1, STATUS= lines, WATCHDOG=1 pings from the event loop, and
logging to the journal with fields.

Uses systemd-python (the `board` extra) when the service manager asked for it (NOTIFY_SOCKET
or JOURNAL_STREAM set); elsewhere notifications are off and logs go to stderr. The watchdog
pings come from a task on the daemon's own loop, so a blocked loop stops them and systemd
restarts the service (`WatchdogSec=` in deploy/uscal.service).
"""

from __future__ import annotations

import asyncio
import logging
import os
from typing import Any

log = logging.getLogger("uscal.systemd")


class Notifier:
    def __init__(self) -> None:
        self._notify: Any = None
        if os.environ.get("NOTIFY_SOCKET"):
            try:
                from systemd import daemon as sd_daemon
            except ImportError:
                log.warning(
                    "NOTIFY_SOCKET is set but systemd-python is missing (pip install "
                    "'uscal[board]'): no READY=1 or watchdog pings, systemd will time out"
                )
            else:
                self._notify = sd_daemon.notify
        usec = os.environ.get("WATCHDOG_USEC", "")
        self.watchdog_s = int(usec) / 1e6 / 2 if usec.isdigit() and int(usec) > 0 else None
        self.sent = 0

    @property
    def enabled(self) -> bool:
        return self._notify is not None

    def send(self, *lines: str) -> None:
        if self._notify is None:
            return
        try:
            self._notify("\n".join(lines))
            self.sent += 1
        except OSError as exc:  # the manager's socket went away: nothing to tell any more
            log.debug("sd_notify: %s", exc)

    def ready(self, status: str) -> None:
        self.send("READY=1", f"STATUS={status}")
        if self.enabled:
            log.info("told systemd READY=1 (%s)", status)

    def status(self, text: str) -> None:
        self.send(f"STATUS={text}")

    def stopping(self) -> None:
        self.send("STOPPING=1")

    async def watchdog(self) -> None:
        """Ping every half watchdog period, from the event loop, until cancelled."""
        if self.watchdog_s is None or not self.enabled:
            return
        while True:
            self.send("WATCHDOG=1")
            await asyncio.sleep(self.watchdog_s)


def journal_handler() -> logging.Handler | None:
    """A journal handler when running under systemd; events carry USCAL_EVENT/USCAL_STATE."""
    if not os.environ.get("JOURNAL_STREAM") and not os.environ.get("INVOCATION_ID"):
        return None
    try:
        from systemd.journal import JournalHandler
    except ImportError:
        return None
    handler: logging.Handler = JournalHandler(SYSLOG_IDENTIFIER="uscal")
    return handler
