"""`uscal bench ...`: measurements written to files in an output folder.

`solve`: solver timings for 10, 100 and 1000 pairs. `fuzz`: mutated MCU frames through the
host decoder (crashes, throughput).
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
