"""The daemon wired to the simulated rig: what `uscal sim`, the benchmarks and the tests run."""

from __future__ import annotations

import asyncio
import contextlib
import socket
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from uscal.daemon.config import Config, sim_config
from uscal.daemon.console import Console, recent_log, serve_daemon
from uscal.daemon.publish import Publisher
from uscal.daemon.service import Daemon
from uscal.daemon.sim.rig import SimRig, build_rig
from uscal.daemon.store import Store


@dataclass
class SimStack:
    daemon: Daemon
    rig: SimRig
    store: Store
    config: Config
    console: Console

    def close(self) -> None:
        self.rig.stop()
        self.store.close()


def build_sim_stack(config: Config, state_dir: Path, points: int) -> SimStack:
    """Simulated devices, the store, the daemon and its console on the rig's pty.

    `config` is already the simulation's (`sim_config`); the returned one points at the
    simulated devices.
    """
    recent = recent_log()
    rig, config = build_rig(config, state_dir, points)
    store = Store(config.store.path)
    config = config.replace("rig", id=store.rig_id(config.rig.id))
    daemon = Daemon(
        config,
        rig.world.geometry,
        rig.camera,
        rig.ultrasound,
        store,
        Publisher(config.zenoh, config.rig.id, store.calibration),
        extent=rig.world.image_extent(),
    )
    console = Console(daemon, config.console, rig.console.open_port, recent)
    return SimStack(daemon, rig, store, config, console)


def free_port() -> int:
    """A free TCP port on loopback, for a Zenoh endpoint of one's own."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def loopback_sim_config(state_dir: Path) -> Config:
    """The simulation's config, its state in `state_dir`, Zenoh on a free loopback port."""
    return sim_config(Config(), state_dir).replace("zenoh", listen=[f"tcp/127.0.0.1:{free_port()}"])


@contextlib.asynccontextmanager
async def running_sim(
    state_dir: Path, points: int = 6, **section_changes: dict[str, Any]
) -> AsyncIterator[SimStack]:
    """A simulated rig and its daemon, in this process, on a loopback Zenoh port of its own.

    `section_changes` are config changes by section, e.g. `session={"drain_timeout_s": 1}`.
    """
    config = loopback_sim_config(state_dir)
    config = config.replace("session", points=points, min_points=min(points, 6))
    for section, changes in section_changes.items():
        config = config.replace(section, **changes)
    stack = build_sim_stack(config, state_dir, points)
    stop = asyncio.Event()
    task = asyncio.create_task(serve_daemon(stack.daemon, stack.console, stop))
    try:
        if not await stack.daemon.link.wait_connected(10.0):
            why = stack.daemon.link.last_error
            raise RuntimeError(f"the simulated rig board did not connect: {why}")
        await asyncio.sleep(0.3)
        yield stack
    finally:
        stop.set()
        await task
        stack.close()
