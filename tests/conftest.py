"""Shared fixtures: free loopback ports, an in-process simulated rig with its daemon."""

from __future__ import annotations

import asyncio
import contextlib
import socket
from collections.abc import AsyncIterator
from pathlib import Path

import pytest

from uscal.daemon.config import Config, sim_config
from uscal.daemon.console import serve_daemon
from uscal.daemon.sim.stack import SimStack, build_sim_stack


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def port() -> int:
    return free_port()


@contextlib.asynccontextmanager
async def running_sim(
    tmp_path: Path, points: int = 6, **section_changes: dict[str, object]
) -> AsyncIterator[SimStack]:
    """A simulated rig and its daemon, in this process, on a loopback Zenoh port."""
    config = sim_config(Config(), tmp_path).replace(
        "zenoh", listen=[f"tcp/127.0.0.1:{free_port()}"]
    )
    config = config.replace("session", points=points, min_points=min(points, 6))
    for section, changes in section_changes.items():
        config = config.replace(section, **changes)
    stack = build_sim_stack(config, tmp_path, points)
    stop = asyncio.Event()
    task = asyncio.create_task(serve_daemon(stack.daemon, stack.console, stop))
    try:
        assert await stack.daemon.link.wait_connected(10.0), stack.daemon.link.last_error
        await asyncio.sleep(0.3)
        yield stack
    finally:
        stop.set()
        await task
        stack.close()
