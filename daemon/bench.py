"""`uscal bench ...`: measurements written to files in an output folder.

`solve`: solver timings for 10, 100 and 1000 pairs. `fuzz`: mutated MCU frames through the
host decoder (crashes, throughput). `marker`: marker error against the simulated ground truth
and the time to locate it. `needle`: the needle detectors on held-out images. `soak` and
`console-fuzz`: see bench_soak.py. `faults`: see bench_faults.py. `recovery`: see bench_recovery.py.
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
    """Results as JSON, with the machine and Python they were measured on."""
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / name
    where = {"machine": platform.machine(), "python": platform.python_version()}
    path.write_text(json.dumps(where | results, indent=2))
    return path


def bench_fuzz(out_dir: Path, frames: int, seed: int) -> str:
    """Mutated frames through the host decoder: crashes (must be 0) and frames per second."""
    result = fuzz_decoder(frames, seed)
    path = _write(out_dir, "fuzz.json", result.to_dict())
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


def _needle_sets(images: int) -> dict[str, list[tuple[Any, tuple[float, float] | None, Any, str]]]:
    """Held-out sets: (image, tip or None, direction or None, insertion side)."""
    from uscal.daemon.sim.ultrasound import SimUltrasound
    from uscal.daemon.sim.world import make_world
    from uscal.models.needle import synth

    held_out = [(s.image, s.tip, s.direction, s.insertion) for s in synth.batch(9000, images)]
    world = make_world(9100, points=max(images // 5, 10))
    us = SimUltrasound(world, seed=9101)
    x, y, w, h = world.crop
    rig: list[tuple[Any, tuple[float, float] | None, Any, str]] = []
    for i in range(len(world.poses)):
        world.needle = i
        tip = np.array(world.pose.tip_image) + np.array(world.origin_px)
        img = us.render()[y : y + h, x : x + w]
        rig.append((img, (float(tip[0]), float(tip[1])), world.pose.direction, "left"))
    return {"synthetic_held_out": held_out, "rig_sim": rig}


def _score(detector: Any, data: list[Any], repeats: int = 1) -> dict[str, Any]:
    tips, angles, latency = [], [], []
    found_needle = needles = found_empty = empties = 0
    for image, tip, direction, side in data:
        t0 = time.perf_counter()
        result = detector.find_tip(image, side)
        latency.append((time.perf_counter() - t0) * 1000.0)
        if tip is None:
            empties += 1
            found_empty += result.found
            continue
        needles += 1
        if result.found and result.tip is not None:
            found_needle += 1
            tips.append(float(np.hypot(result.tip[0] - tip[0], result.tip[1] - tip[1])))
            cos = abs(float(np.dot(result.direction, direction)))
            angles.append(float(np.degrees(np.arccos(min(1.0, cos)))))
    return {
        "tip_error_px": {"median": float(np.median(tips)), "p95": float(np.percentile(tips, 95))}
        if tips
        else None,
        "angle_error_deg": {
            "median": float(np.median(angles)),
            "p95": float(np.percentile(angles, 95)),
        }
        if angles
        else None,
        "detection_rate": found_needle / needles if needles else None,
        "false_positive_rate": found_empty / empties if empties else None,
        "images": len(data),
        "latency_ms": float(np.median(latency)),
    }


def bench_needle(out_dir: Path, images: int = 300, threads: tuple[int, ...] = (1, 2)) -> str:
    """FP32, INT8 and the classical baseline on held-out images: accuracy and latency."""
    from uscal.models.needle import classical
    from uscal.models.needle.infer import NeedleModel

    sets = _needle_sets(images)
    results: dict[str, Any] = {"sets": {}, "latency_ms": {}}
    detectors: dict[str, Any] = {
        "fp32": NeedleModel("fp32", threads[0]),
        "int8": NeedleModel("int8", threads[0]),
        "classical": classical,
    }
    for name, data in sets.items():
        results["sets"][name] = {k: _score(d, data) for k, d in detectors.items()}
    probe = [item[0] for item in sets["synthetic_held_out"][:50]]
    for n in threads:
        for variant in ("fp32", "int8"):
            model = NeedleModel(variant, n)
            model.probabilities(probe[0])  # warm-up
            best = []
            for image in probe:
                t0 = time.perf_counter()
                model.probabilities(image)
                best.append((time.perf_counter() - t0) * 1000.0)
            results["latency_ms"][f"{variant}_network_{n}_threads"] = float(np.median(best))
    path = _write(out_dir, "needle.json", results)
    lines = [f"needle detection, written to {path}"]
    for set_name, rows in results["sets"].items():
        lines.append(f"  {set_name}:")
        for name, r in rows.items():
            tip, ang = r["tip_error_px"] or {}, r["angle_error_deg"] or {}
            fp = r["false_positive_rate"]
            lines.append(
                f"    {name:<9} tip {tip.get('median', float('nan')):.2f}/"
                f"{tip.get('p95', float('nan')):.2f} px (median/p95), angle "
                f"{ang.get('median', float('nan')):.2f}/{ang.get('p95', float('nan')):.2f} deg, "
                f"detected {100 * (r['detection_rate'] or 0):.1f} %, false positives "
                f"{'-' if fp is None else f'{100 * fp:.1f} %'}, {r['latency_ms']:.1f} ms/frame"
            )
    lines += [f"  network only: {k} {v:.2f} ms" for k, v in results["latency_ms"].items()]
    return "\n".join(lines)


def bench_soak(out_dir: Path, calibrations: int) -> str:
    """Back-to-back simulated calibrations: RSS, file descriptors and threads over time."""
    from uscal.daemon.bench_soak import soak

    result = soak(calibrations)
    path = _write(out_dir, "soak.json", result)
    return (
        f"soak: {result['published']}/{calibrations} calibrations published in "
        f"{result['seconds']:.0f} s; RSS {result['start']['rss_mb']:.1f} -> "
        f"{result['end']['rss_mb']:.1f} MB ({result['rss_growth_mb_after_first']:+.1f} MB after "
        f"the first), fds {result['start']['fds']} -> {result['end']['fds']}, threads "
        f"{result['start']['threads']} -> {result['threads_after_first']} after the first -> "
        f"{result['end']['threads']}; malloc {result['malloc'] or 'defaults'}; written to {path}"
    )


def bench_console_fuzz(out_dir: Path, lines: int, seed: int) -> str:
    """Random bytes and command lines through the service console: crashes must be 0."""
    from uscal.daemon.bench_soak import console_fuzz

    result = console_fuzz(lines, seed)
    path = _write(out_dir, "console_fuzz.json", result)
    return (
        f"console fuzz: {lines} inputs in {result['seconds']:.1f} s: {result['crashes']} crashes, "
        f"{result['lines']} lines dispatched, {result['errors']} refused as junk, "
        f"{result['cancelled']} cancelled; written to {path}"
    )


def bench_faults(out_dir: Path, kills: int, seed: int) -> str:
    """kill -9 at random moments of simulated sessions, then restarts: what survived."""
    from uscal.daemon.bench_faults import faults

    r = faults(kills, seed)
    path = _write(out_dir, "faults.json", r)
    return (
        f"faults: {r['survived']}/{kills} kills survived; {r['lost_pairs']} of "
        f"{r['acknowledged_pairs']} acknowledged pairs lost, {r['integrity_failures']} integrity "
        f"failures, {r['bad_calibrations']} bad and {r['half_done']} half-done calibrations; "
        f"{r['restarts_published']} restarts "
        f"published ({r['resumed_sessions']} resumed a session), median restart-to-publish "
        f"{r['restart_s_median']:.1f} s; written to {path}"
    )


def bench_recovery(out_dir: Path) -> str:
    """Each device fault once on the simulated rig: survived, and how long recovery took."""
    from uscal.daemon.bench_recovery import recovery

    results = recovery()
    path = _write(out_dir, "recovery.json", results)

    def seconds(value: float | None) -> str:
        return "never" if value is None else f"{value:.2f} s"

    lines = []
    for name, r in results.items():
        if "skipped" in r:
            lines.append(f"  {name}: skipped ({r['skipped']})")
            continue
        detail = f"recovered in {seconds(r['recovery_s'])}"
        if "detect_s" in r:
            detail = f"seen in {seconds(r['detect_s'])}, " + detail
        lines.append(f"  {name}: {'survived' if r['survived'] else 'NOT SURVIVED'}, {detail}")
    return "\n".join([f"recovery (written to {path}):", *lines])
