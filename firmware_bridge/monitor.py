"""`uscal mcu monitor`: print the decoded MCU traffic, for field service.

Acts as the host (so the board's pump safety sees heartbeats and the link comes up as
usual); run it while the daemon is stopped, since only one program can own the port.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from typing import TextIO

from uscal.firmware_bridge.firmware import messages as m
from uscal.firmware_bridge.link import LinkState, McuEvent, McuLink
from uscal.firmware_bridge.protocol import Message, describe


def _stamp() -> str:
    now = time.time()
    return time.strftime("%H:%M:%S", time.localtime(now)) + f".{int(now % 1 * 1000):03d}"


async def monitor(port: str, out: TextIO, heartbeats: bool = False, seconds: float = 0.0) -> int:
    """Print traffic until cancelled, or for `seconds` when that is > 0."""

    def on_traffic(direction: str, msg: Message) -> None:
        if heartbeats or msg.type != m.HEARTBEAT:
            print(f"{_stamp()} {direction} {describe(msg)}", file=out, flush=True)

    def on_event(event: McuEvent) -> None:
        if isinstance(event, LinkState):
            state = "up" if event.up else "lost"
            print(f"{_stamp()} link {state}: {event.reason}", file=out, flush=True)

    link = McuLink(port, on_event, on_traffic=on_traffic)
    task = asyncio.create_task(link.run())
    print(f"{_stamp()} monitoring {port} (Ctrl-C to stop)", file=out, flush=True)
    deadline = time.monotonic() + seconds if seconds > 0 else None
    bad = (0, 0)
    try:
        while deadline is None or time.monotonic() < deadline:
            await asyncio.sleep(0.2)
            now_bad = (link.decoder.bad_frames, link.bad_messages)
            if now_bad != bad:
                print(
                    f"{_stamp()} !! {now_bad[0]} bad frames, {now_bad[1]} bad messages dropped "
                    "so far",
                    file=out,
                    flush=True,
                )
                bad = now_bad
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
    return 0
