"""Shared fixtures: free loopback ports, an in-process simulated rig with its daemon."""

from __future__ import annotations

import asyncio
import contextlib
import socket
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from uscal.daemon.config import Config, sim_config
from uscal.daemon.console import Console
from uscal.daemon.publish import Publisher
from uscal.daemon.runner import recent_log, serve_daemon
from uscal.daemon.service import Daemon
from uscal.daemon.sim.rig import SimRig, build_rig
from uscal.daemon.store import Store


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def port() -> int:
    return free_port()


@dataclass
class Running:
    daemon: Daemon
    rig: SimRig
    store: Store
    config: Config
    console: Console


@contextlib.asynccontextmanager
async def running_sim(
    tmp_path: Path, points: int = 6, **section_changes: dict[str, object]
) -> AsyncIterator[Running]:
    """A simulated rig and its daemon, in this process, on a loopback Zenoh port."""
    config = sim_config(Config(), tmp_path).replace(
        "zenoh", listen=[f"tcp/127.0.0.1:{free_port()}"]
    )
    config = config.replace("session", points=points, min_points=min(points, 6))
    for section, changes in section_changes.items():
        config = config.replace(section, **changes)
    rig, config = build_rig(config, tmp_path, points)
    store = Store(config.store.path)
    daemon = Daemon(
        config,
        rig.world.geometry,
        rig.camera,
        rig.ultrasound,
        store,
        Publisher(config.zenoh, config.rig.id, store.calibration),
        extent=rig.world.image_extent(),
    )
    console = Console(daemon, config.console, rig.console.open_port, recent_log())
    stop = asyncio.Event()
    task = asyncio.create_task(serve_daemon(daemon, console, stop))
    try:
        assert await daemon.link.wait_connected(10.0), daemon.link.last_error
        await asyncio.sleep(0.3)
        yield Running(daemon, rig, store, config, console)
    finally:
        stop.set()
        await task
        rig.stop()
        store.close()
