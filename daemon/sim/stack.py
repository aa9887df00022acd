"""The daemon wired to the simulated rig: what `uscal sim`, the benchmarks and the tests run."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from uscal.daemon.config import Config
from uscal.daemon.console import Console, recent_log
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
