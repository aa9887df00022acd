"""The host link against the real firmware logic on a simulated board behind a pty."""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator
from pathlib import Path

from uscal.firmware_bridge.firmware import messages as m
from uscal.firmware_bridge.link import LinkState, McuEvent, McuLink
from uscal.firmware_bridge.protocol import Message
from uscal.firmware_bridge.sim.mcu import SimMcu
from uscal.firmware_bridge.sim.physics import Sink


async def _wait_for(predicate, timeout: float = 5.0) -> bool:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        await asyncio.sleep(0.02)
    return False


@contextlib.asynccontextmanager
async def linked(
    tmp_path: Path, sink: Sink | None = None, holes: tuple[int, int] = (0, 0), **link_args: float
) -> AsyncIterator[tuple[SimMcu, McuLink, list[McuEvent]]]:
    """A simulated board on a pty and a connected host link that records its events."""
    mcu = SimMcu(tmp_path / "mcu", sink or Sink(0.2), holes).start()
    events: list[McuEvent] = []
    link = McuLink(str(tmp_path / "mcu"), events.append, **link_args)
    task = asyncio.create_task(link.run())
    try:
        assert await link.wait_connected(5)
        yield mcu, link, events
    finally:
        task.cancel()
        mcu.stop()


def _buttons(events: list[McuEvent]) -> list[tuple[int, ...]]:
    return [e.fields for e in events if isinstance(e, Message) and e.type == m.BUTTON]


def test_presses_arrive_once_and_unplug_replug_recovers(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with linked(tmp_path, holes=(1, 2), heartbeat_timeout_s=1.0) as (mcu, link, events):
            mcu.press(m.BUTTON_CAPTURE, 0.05)
            assert await _wait_for(lambda: len(_buttons(events)) == 1)
            mcu.press(m.BUTTON_CALIBRATE, 1.0)  # a long press
            assert await _wait_for(lambda: len(_buttons(events)) == 2)
            assert _buttons(events) == [
                (m.BUTTON_CAPTURE, m.PRESS_SHORT, 1),
                (m.BUTTON_CALIBRATE, m.PRESS_LONG, 2),
            ]
            brackets = [e.fields for e in events if isinstance(e, Message) and e.type == m.BRACKET]
            assert brackets and brackets[0] == (1, 2)

            unplugged = time.monotonic()
            mcu.unplug()
            assert await _wait_for(
                lambda: not link.connected, timeout=link.heartbeat_timeout_s + 0.5
            )
            lost_after = time.monotonic() - unplugged
            assert lost_after <= link.heartbeat_timeout_s + 0.5
            mcu.plug()
            assert await _wait_for(lambda: link.connected, timeout=5)
            mcu.press(m.BUTTON_ABORT, 0.05)
            assert await _wait_for(lambda: len(_buttons(events)) == 3)
            await asyncio.sleep(0.5)  # retransmissions would show up as repeats here
            assert _buttons(events)[2] == (m.BUTTON_ABORT, m.PRESS_SHORT, 1)
            assert len(_buttons(events)) == 3
            states = [e.up for e in events if isinstance(e, LinkState)]
            assert states == [True, False, True]

    asyncio.run(scenario())


def test_lost_acks_are_retransmitted_without_double_delivery(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with linked(tmp_path) as (mcu, link, events):
            original = link._write
            dropped: list[Message] = []

            def drop_acks(msg: Message) -> None:
                if msg.type == m.ACK and len(dropped) < 3:
                    dropped.append(msg)
                    return
                original(msg)

            link._write = drop_acks  # type: ignore[method-assign]
            mcu.press(m.BUTTON_CAPTURE, 0.05)
            assert await _wait_for(lambda: len(dropped) == 3)
            assert await _wait_for(lambda: mcu.firmware.in_flight is None)  # type: ignore[union-attr]
            assert len(_buttons(events)) == 1
            assert link.duplicates_dropped >= 2

    asyncio.run(scenario())


def test_firmware_stops_the_pump_when_the_host_goes_silent(tmp_path: Path) -> None:
    async def scenario() -> None:
        sink = Sink(fill_s=60.0)
        mcu = SimMcu(tmp_path / "mcu", sink).start()
        link = McuLink(str(tmp_path / "mcu"), lambda e: None)
        task = asyncio.create_task(link.run())
        try:
            assert await link.wait_connected(5)
            assert await link.command(m.PUMP, m.PUMP_FILL)
            assert await _wait_for(lambda: mcu.hal.pump == m.PUMP_FILL, 1.0)
            task.cancel()  # the host process hangs or dies: no more heartbeats
            silent = time.monotonic()
            assert await _wait_for(lambda: mcu.hal.pump == m.PUMP_STOP, 5.0)
            assert 2.5 <= time.monotonic() - silent <= 4.5
        finally:
            task.cancel()
            mcu.stop()

    asyncio.run(scenario())


def test_garbage_on_the_line_is_counted_and_the_link_stays_up(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with linked(tmp_path) as (mcu, link, events):
            mcu.hal.write(b"\x00garbage\xff\x13\x37\x00" + bytes(range(1, 200)) + b"\x00")
            mcu.press(m.BUTTON_CAPTURE, 0.05)
            assert await _wait_for(lambda: len(_buttons(events)) == 1)
            assert link.decoder.bad_frames >= 2
            assert link.connected

    asyncio.run(scenario())
