"""`uscal bench ...`: measurements written to files in an output folder.

`solve`: solver timings for 10, 100 and 1000 pairs. `fuzz`: mutated MCU frames through the
host decoder (crashes, throughput). `marker`: marker error against the simulated ground truth
and the time to locate it.
"""

from __future__ import annotations

import json
import platform
import time
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from uscal.daemon.calibration import solve
from uscal.daemon.calibration.models import apply
from uscal.daemon.sim.world import SEED_T_PROBE_FROM_IMAGE
from uscal.firmware_bridge.fuzz import fuzz_decoder

SIZES = (10, 100, 1000)


def _pairs(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    T_cp = np.eye(4)
    T_cp[:3, 3] = [35.31, -50.24, 349.0]
    side = int(np.ceil(np.sqrt(n)))
    grid = np.stack(np.meshgrid(np.arange(side), np.arange(side)), axis=-1).reshape(-1, 2)[:n]
    cell = np.array([240.0, 240.0]) / side  # a jittered grid: no two tips closer than 1 px
    img = (grid + rng.uniform(0.25, 0.75, (n, 2))) * cell - [120.0, 0.0]
    cam = apply(T_cp @ SEED_T_PROBE_FROM_IMAGE, img) + rng.normal(0, 0.5, (n, 3))
    return img + np.clip(rng.normal(0, 0.75, img.shape), -1, 1), cam, T_cp


def _time(fn: Any, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best * 1000.0


def bench_solve(out_dir: Path) -> str:
    """Best-of-N wall time (ms) of each model's solve with leave-one-out, auto, bootstrap."""
    results: dict[str, Any] = {
        "unit": "ms (best of repeats)",
        "machine": platform.machine(),
        "python": platform.python_version(),
        "sizes": {},
    }
    for n in SIZES:
        img, cam, T_cp = _pairs(n, seed=n)
        repeats = 5 if n <= 100 else 2
        run = partial(solve, img, cam, T_cp)
        row = {
            m: _time(partial(run, m, bootstrap=0), repeats)
            for m in ("affine", "similarity", "anisotropic", "auto")
        }
        row["auto+bootstrap200"] = _time(partial(run, "auto", bootstrap=200), 1)
        results["sizes"][str(n)] = row
    path = _write(out_dir, "solve.json", results)
    lines = [f"solver timings (ms), written to {path}"]
    lines += [
        f"  {n:>5} pairs: " + ", ".join(f"{k} {v:.1f}" for k, v in row.items())
        for n, row in results["sizes"].items()
    ]
    return "\n".join(lines)


def _write(out_dir: Path, name: str, results: dict[str, Any]) -> Path:
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / name
    path.write_text(json.dumps(results, indent=2))
    return path


def bench_fuzz(out_dir: Path, frames: int, seed: int) -> str:
    """Mutated frames through the host decoder: crashes (must be 0) and frames per second."""
    result = fuzz_decoder(frames, seed)
    results: dict[str, Any] = {"machine": platform.machine(), "python": platform.python_version()}
    results |= result.to_dict()
    path = _write(out_dir, "fuzz.json", results)
    return (
        f"fuzz: {result.frames} mutated frames in {result.seconds:.1f} s "
        f"({result.frames_per_s:,.0f} frames/s), {result.crashes} crashes, "
        f"{result.bad_frames} bad frames dropped, {result.mutated_passed_crc} mutated frames "
        f"passed the CRC ({result.protocol_errors} of all payloads refused as messages); "
        f"written to {path}"
    )


def bench_marker(out_dir: Path, positions: int = 200, frames: int = 5, seed: int = 31) -> str:
    """Marker error against the simulated ground truth, and the time to locate per capture."""
    from uscal.daemon.config import MarkerConfig
    from uscal.daemon.sim.camera import SimCamera
    from uscal.daemon.sim.world import make_world
    from uscal.daemon.vision.marker import MarkerError, locate

    world = make_world(seed, points=positions)
    camera = SimCamera(world, seed=seed)
    cfg = MarkerConfig(radius_mm=world.marker_radius_mm)
    errors, locate_ms, render_ms, refused = [], [], [], 0
    for i in range(positions):
        world.needle = i
        t0 = time.perf_counter()
        grabbed = camera.grab(frames)
        t1 = time.perf_counter()
        try:
            fix = locate(grabbed, cfg)
        except MarkerError:
            refused += 1
            continue
        locate_ms.append((time.perf_counter() - t1) * 1000.0)
        render_ms.append((t1 - t0) * 1000.0)
        errors.append(fix.p_camera - world.tip_camera())
    e = np.array(errors)
    lateral, depth = np.hypot(e[:, 0], e[:, 1]), np.abs(e[:, 2])
    results: dict[str, Any] = {
        "machine": platform.machine(),
        "positions": positions,
        "frames_per_capture": frames,
        "depth_noise_mm_at_350": camera.depth_noise_mm,
        "refused": refused,
        "lateral_mm": {
            "median": float(np.median(lateral)),
            "p95": float(np.percentile(lateral, 95)),
        },
        "depth_mm": {"median": float(np.median(depth)), "p95": float(np.percentile(depth, 95))},
        "locate_ms_per_capture": {
            "median": float(np.median(locate_ms)),
            "p95": float(np.percentile(locate_ms, 95)),
        },
        "sim_render_ms_per_capture": float(np.median(render_ms)),
    }
    path = _write(out_dir, "marker.json", results)
    lat, dep, ms = results["lateral_mm"], results["depth_mm"], results["locate_ms_per_capture"]
    return (
        f"marker over {positions} positions ({frames} frames each, {refused} refused): lateral "
        f"median {lat['median']:.3f} / p95 {lat['p95']:.3f} mm, depth median "
        f"{dep['median']:.3f} / p95 {dep['p95']:.3f} mm; locate {ms['median']:.1f} ms per "
        f"capture (p95 {ms['p95']:.1f}); written to {path}"
    )
