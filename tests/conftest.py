"""Shared fixtures: a free loopback port."""

from __future__ import annotations

import pytest

from uscal.daemon.sim.stack import free_port


@pytest.fixture
def port() -> int:
    return free_port()
