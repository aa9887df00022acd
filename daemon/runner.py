"""Start the daemon: `uscal run` on real hardware, `uscal sim` on the simulated rig."""

from __future__ import annotations

import asyncio
import json
import logging
import signal
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from uscal.daemon.capture.frames import CaptureError
from uscal.daemon.config import SIM_PIN, Config, sim_config
from uscal.daemon.console import Console, recent_log, serve_daemon
from uscal.daemon.geometry import load_geometry
from uscal.daemon.publish import Publisher
from uscal.daemon.service import Daemon
from uscal.daemon.sim.rig import SimRig, operate
from uscal.daemon.sim.stack import build_sim_stack
from uscal.daemon.store import Store

log = logging.getLogger("uscal")


def _stop_on_signals(stop: asyncio.Event) -> None:
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)


def open_hardware(config: Config) -> tuple[Any, Any]:
    """The configured camera and US grabber backends (each imports its library only now).

    Nothing is opened yet: the daemon checks the devices when it starts and goes to `fault`,
    still serving, while one is missing.
    """
    if config.camera.backend == "realsense":
        from uscal.daemon.capture.realsense import RealSenseCamera

        camera: Any = RealSenseCamera(config.camera)
    elif config.camera.backend == "oak":
        from uscal.daemon.capture.oak import OakCamera

        camera = OakCamera(config.camera)
    else:
        raise CaptureError('[camera] backend = "sim" runs only under `uscal sim`')
    if config.ultrasound.backend != "uvc":
        raise CaptureError('[ultrasound] backend = "sim" runs only under `uscal sim`')
    from uscal.daemon.capture.ultrasound import UvcGrabber

    return camera, UvcGrabber(config.ultrasound)


async def run_hardware(config: Config) -> int:
    recent = recent_log()
    geometry = load_geometry(config.rig.geometry)
    camera, ultrasound = open_hardware(config)
    store = Store(config.store.path)
    config = config.replace("rig", id=store.rig_id(config.rig.id))
    publisher = Publisher(config.zenoh, config.rig.id, store.calibration)
    daemon = Daemon(config, geometry, camera, ultrasound, store, publisher)
    console = Console(daemon, config.console, recent=recent) if config.console.port else None
    stop = asyncio.Event()
    _stop_on_signals(stop)
    await serve_daemon(daemon, console, stop)
    store.close()
    return 0


def summary(payload: dict[str, Any], rig: SimRig) -> dict[str, Any]:
    """The published calibration against the simulated ground truth."""
    errors = rig.world.mapping_error_mm(np.array(payload["T_camera_from_image"]))
    return {
        "calibration": payload["id"],
        "model": payload["model"],
        "pairs": len(payload["residuals_mm"]),
        "cr_mm": payload["cr_mm"],
        "tre_mm": payload["tre_mm"],
        "loo_tre_mm": payload["loo_tre_mm"],
        "mm_per_px": payload["mm_per_px"],
        "truth_tre_mm": float(np.sqrt((errors**2).mean())),
        "truth_max_mm": float(errors.max()),
        "T_probe_from_image": payload["T_probe_from_image"],
        "T_probe_from_image_truth": rig.world.T_probe_from_image.tolist(),
    }


async def run_sim(
    config: Config, points: int, serve: bool, state_dir: Path | None, as_json: bool
) -> int:
    with tempfile.TemporaryDirectory(prefix="uscal-sim-") as tmp:
        state = state_dir or Path(tmp)
        state.mkdir(parents=True, exist_ok=True)
        stack = build_sim_stack(sim_config(config, state), state, points)
        daemon, rig, console = stack.daemon, stack.rig, stack.console
        log.info("service console: picocom %s (PIN %s)", rig.console.path, SIM_PIN)
        stop = asyncio.Event()
        _stop_on_signals(stop)
        runner = asyncio.create_task(serve_daemon(daemon, console, stop))
        result = 1
        try:
            if not await daemon.link.wait_connected(10.0):
                log.error("the simulated MCU did not connect: %s", daemon.link.last_error)
                return 1
            await asyncio.sleep(0.2)  # the board's bracket and level reports
            try:
                resumed = daemon.session
                published = await operate(
                    rig, points, resumed_pairs=len(resumed.pair_ids) if resumed else None
                )
            except TimeoutError as exc:
                log.error("simulated operator gave up: %s (daemon: %s)", exc, daemon.last_message)
                published = False
            if not published or daemon.last_calibration is None:
                log.error("the simulated calibration was not published: %s", daemon.last_message)
            else:
                info = summary(daemon.last_calibration, rig)
                if as_json:
                    print(json.dumps(info), flush=True)
                else:
                    print(human_summary(info), flush=True)
                result = 0
            if serve:
                log.info("serving the calibration until stopped (Ctrl-C)")
                await stop.wait()
        finally:
            stop.set()
            await runner
            stack.close()
        return result


def human_summary(info: dict[str, Any]) -> str:
    rows = "\n".join(
        "    " + "  ".join(f"{v:9.4f}" for v in row) for row in info["T_probe_from_image"]
    )
    return (
        f"published {info['calibration']} ({info['model']}, {info['pairs']} pairs)\n"
        f"  CR {info['cr_mm']:.3f} mm, TRE {info['tre_mm']:.3f} mm, "
        f"leave-one-out TRE {info['loo_tre_mm']:.3f} mm\n"
        f"  mm/px {info['mm_per_px'][0]:.4f} x {info['mm_per_px'][1]:.4f}\n"
        f"  T_probe_from_image:\n{rows}\n"
        f"  against the simulated ground truth over the whole image: "
        f"TRE {info['truth_tre_mm']:.3f} mm, max {info['truth_max_mm']:.3f} mm"
    )
