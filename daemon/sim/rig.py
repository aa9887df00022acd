"""The whole rig in simulation: world, sink, MCU on a pty, camera, US, and an operator.

The operator behaves like a person at the rig: sets the needle, presses a button on the
simulated board, and watches the board's status LED to know when to go on.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
from dataclasses import dataclass
from pathlib import Path

from uscal.daemon.config import Config
from uscal.daemon.sim.camera import SimCamera
from uscal.daemon.sim.console_pty import ConsolePty
from uscal.daemon.sim.ultrasound import SimUltrasound
from uscal.daemon.sim.world import SimWorld, make_world
from uscal.firmware_bridge.firmware import messages as m
from uscal.firmware_bridge.sim.mcu import SimMcu
from uscal.firmware_bridge.sim.physics import Sink

log = logging.getLogger("uscal.sim")


@dataclass
class SimRig:
    world: SimWorld
    sink: Sink
    mcu: SimMcu
    camera: SimCamera
    ultrasound: SimUltrasound
    console: ConsolePty

    def stop(self) -> None:
        self.mcu.stop()
        self.console.close()


def build_rig(config: Config, state_dir: Path, points: int) -> tuple[SimRig, Config]:
    """Start the simulated devices; returns them and the config that points the daemon at them."""
    seed = config.sim.seed
    world = make_world(seed, points=max(points * 3, 30))
    world.marker_radius_mm = config.marker.radius_mm
    sink = Sink(config.sim.pump_s)
    mcu = SimMcu(state_dir / "mcu-tty", sink, world.holes).start()
    rig = SimRig(
        world=world,
        sink=sink,
        mcu=mcu,
        camera=SimCamera(world, sink, config.sim.depth_noise_mm, seed=seed + 1),
        ultrasound=SimUltrasound(world, sink, config.sim.tip_blur_px, seed=seed + 2),
        console=ConsolePty(state_dir / "console-tty"),
    )
    x, y, w, h = world.crop
    config = dataclasses.replace(
        config,
        mcu=dataclasses.replace(config.mcu, port=str(mcu.port_path)),
        console=dataclasses.replace(config.console, port=str(rig.console.path)),
        ultrasound=dataclasses.replace(
            config.ultrasound,
            crop=[x, y, w, h],
            origin_px=list(world.origin_px),
            insertion="left",
        ),
    )
    return rig, config


async def _next_led(rig: SimRig, since: int, timeout: float, ignore: tuple[int, ...]) -> int | None:
    """The first LED pattern set after history index `since` that is not in `ignore`."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout
    while loop.time() < deadline:
        outcome = [p for p in rig.mcu.hal.led_history[since:] if p not in ignore]
        if outcome:
            return outcome[0]
        await asyncio.sleep(0.02)
    return None


async def press(
    rig: SimRig, button: int, hold_s: float = 0.06, timeout: float = 30.0
) -> int | None:
    """Press a button on the simulated board; the LED pattern that answers it (not busy)."""
    before = len(rig.mcu.hal.led_history)
    rig.mcu.press(button, hold_s)
    return await _next_led(rig, before, timeout, (m.LED_BUSY,))


async def operate(
    rig: SimRig, points: int, timeout_per_step: float = 30.0, resumed_pairs: int | None = None
) -> bool:
    """Run one calibration as an operator: CALIBRATE, then CAPTURE until it is published.

    The operator knows only what the LED says: ok (pair stored), error (rejected: move on
    to the next needle position), busy (capturing or solving), done (published). Once
    `points` pairs are in, a busy right after an ok is a solve, so the operator watches for
    its outcome. True when published.
    With `resumed_pairs` (a session the daemon resumed after a restart, as the console
    shows it) the operator skips CALIBRATE and goes on capturing.
    """
    if resumed_pairs is None:
        before = len(rig.mcu.hal.led_history)
        rig.mcu.press(m.BUTTON_CALIBRATE, 0.08)
        if await _next_led(rig, before, timeout_per_step, ()) is None:
            raise TimeoutError("the daemon did not answer the CALIBRATE press")
    stored = resumed_pairs or 0
    for tries in range(len(rig.world.poses)):
        rig.world.needle = tries
        before = len(rig.mcu.hal.led_history)
        rig.mcu.press(m.BUTTON_CAPTURE, 0.08)
        led = await _next_led(rig, before, timeout_per_step, (m.LED_BUSY,))
        if led is None:
            raise TimeoutError(f"no LED answer to capture {tries + 1}")
        log.info("operator: capture %d -> %s", tries + 1, m.LED_NAMES[led])
        if led != m.LED_OK:
            continue
        stored += 1
        if stored >= points:
            # A solve shows as busy right after the ok; none (a refused solve dropped
            # outliers, so the daemon has fewer pairs than it needs): go on capturing.
            ok_at = rig.mcu.hal.led_history.index(m.LED_OK, before)
            if await _next_led(rig, ok_at + 1, 1.0, ()) != m.LED_BUSY:
                continue
            solved = await _next_led(rig, ok_at + 1, timeout_per_step, (m.LED_BUSY,))
            if solved == m.LED_DONE:
                return True
    return False
