"""The `uscal` command line: run, sim, watch, solve, needle, mcu, console, bench."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import sys
from pathlib import Path

from uscal.daemon import __version__
from uscal.daemon.config import Config, ConfigError, load_config

log = logging.getLogger("uscal")


def _setup_logging(verbose: bool) -> None:
    """The journal (with fields) under systemd, stderr elsewhere."""
    from uscal.daemon.notify import journal_handler

    level = logging.DEBUG if verbose else logging.INFO
    journal = journal_handler()
    if journal is not None:
        logging.basicConfig(level=level, handlers=[journal])
        return
    logging.basicConfig(
        level=level,
        format="%(asctime)s %(levelname)-7s %(name)s: %(message)s",
        datefmt="%H:%M:%S",
        stream=sys.stderr,
    )


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uscal", description="US probe calibration appliance")
    p.add_argument("--version", action="version", version=f"uscal {__version__}")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = p.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="run the daemon on the rig's hardware")
    run.add_argument("--config", required=True, type=Path, help="TOML config file")

    sim = sub.add_parser("sim", help="run the daemon on the simulated rig, through a calibration")
    sim.add_argument("--config", type=Path, help="TOML config (backends are replaced by the sim)")
    sim.add_argument("--points", type=int, default=10, help="pairs to capture (default 10)")
    sim.add_argument("--seed", type=int, help="world seed (default: the config's [sim] seed)")
    sim.add_argument(
        "--listen",
        action="append",
        help="Zenoh listen endpoint (repeatable; default tcp/127.0.0.1:7447)",
    )
    sim.add_argument("--rig-id", help="rig id (default: the config's)")
    sim.add_argument("--state-dir", type=Path, help="keep the database here (default: temporary)")
    sim.add_argument("--serve", action="store_true", help="keep serving after publishing")
    sim.add_argument("--json", action="store_true", help="print the result as one JSON line")

    watch = sub.add_parser("watch", help="a robot arm's view: print each published calibration")
    watch.add_argument(
        "--connect",
        action="append",
        default=None,
        help="Zenoh endpoint of the daemon (default tcp/127.0.0.1:7447)",
    )
    watch.add_argument("--rig-id", default="rig-01")
    watch.add_argument("--count", type=int, default=0, help="exit after N calibrations (0: never)")
    watch.add_argument(
        "--timeout", type=float, default=0.0, help="give up after S seconds (0: never)"
    )

    solve = sub.add_parser("solve", help="solve a calibration offline from PAIRS.csv")
    solve.add_argument("pairs", type=Path, help="CSV with header u,v,x,y,z (px, mm)")
    group = solve.add_mutually_exclusive_group(required=True)
    group.add_argument(
        "--camera-from-probe", metavar="TX,TY,TZ", help="translation of T_camera_from_probe in mm"
    )
    group.add_argument(
        "--camera-from-probe-file",
        type=Path,
        metavar="FILE",
        help="full 4x4 T_camera_from_probe, 4 rows of 4 numbers",
    )
    solve.add_argument(
        "--model", default="auto", choices=("affine", "similarity", "anisotropic", "auto")
    )
    solve.add_argument("--bootstrap", type=int, default=200, help="bootstrap rounds (0: none)")
    solve.add_argument("--json", action="store_true", help="one JSON object on stdout")

    mcu = sub.add_parser("mcu", help="the rig board: flash its firmware, watch its traffic")
    mcu_sub = mcu.add_subparsers(dest="mcu_command", required=True)
    monitor = mcu_sub.add_parser("monitor", help="print decoded traffic (stop the daemon first)")
    monitor.add_argument("--port", default="/dev/uscal-mcu", help="serial port of the board")
    monitor.add_argument("--heartbeats", action="store_true", help="show heartbeats too")
    monitor.add_argument("--seconds", type=float, default=0.0, help="stop after S s (0: never)")
    flash = mcu_sub.add_parser("flash", help="copy the firmware to the board with mpremote")
    flash.add_argument("--port", default="/dev/uscal-mcu", help="serial port of the board")
    flash.add_argument("--dry-run", action="store_true", help="print the mpremote commands")

    needle = sub.add_parser("needle", help="find the needle tip in US image files")
    needle.add_argument("images", nargs="+", type=Path, help="PNG or JPEG files, any size")
    needle.add_argument("--model", default="int8", choices=("int8", "fp32", "classical"))
    needle.add_argument("--insertion", default="auto", choices=("left", "right", "auto"))
    needle.add_argument("--json", action="store_true", help="one JSON object per image")

    certs = sub.add_parser("certs", help="TLS certificates and Zenoh configs for the rig network")
    certs_sub = certs.add_subparsers(dest="certs_command", required=True)
    certs_init = certs_sub.add_parser("init", help="a CA, daemon and robot certificates, configs")
    certs_init.add_argument("directory", type=Path, help="where to write them (new folder)")
    certs_init.add_argument("--rig-id", default="rig-01")
    certs_init.add_argument("--robot", action="append", required=True, help="robot name (repeat)")
    certs_init.add_argument(
        "--host", action="append", help="the daemon's DNS name or IP (repeat; default localhost)"
    )
    certs_init.add_argument("--port", type=int, default=7447)

    console = sub.add_parser("console", help="the service console's PIN")
    console_sub = console.add_subparsers(dest="console_command", required=True)
    hash_pin = console_sub.add_parser("hash-pin", help="print a pin_hash line for the config")
    hash_pin.add_argument("--stdin", action="store_true", help="read the PIN from stdin")

    bench = sub.add_parser("bench", help="benchmarks; results go to a file")
    bench.add_argument(
        "what",
        choices=("solve", "fuzz", "marker", "needle", "soak", "console-fuzz", "faults", "recovery"),
    )
    bench.add_argument("--out", type=Path, default=Path("bench-results"), help="output folder")
    bench.add_argument(
        "--frames", type=int, default=1_000_000, help="fuzz: mutated frames (default 1e6)"
    )
    bench.add_argument("--seed", type=int, default=1, help="fuzz: random seed")
    bench.add_argument(
        "--positions", type=int, default=200, help="marker: needle positions (default 200)"
    )
    bench.add_argument("--images", type=int, default=300, help="needle: held-out images")
    bench.add_argument("--calibrations", type=int, default=200, help="soak: calibrations")
    bench.add_argument("--lines", type=int, default=100_000, help="console-fuzz: input lines")
    bench.add_argument("--kills", type=int, default=100, help="faults: kill -9 rounds")
    return p


def _cmd_solve(args: argparse.Namespace) -> int:
    from uscal.daemon.calibration import SolveInputError, solve
    from uscal.daemon.pairs_csv import parse_translation, read_matrix, read_pairs
    from uscal.daemon.solve_report import report

    try:
        p_image, p_camera = read_pairs(args.pairs)
        if args.camera_from_probe is not None:
            T = parse_translation(args.camera_from_probe)
        else:
            T = read_matrix(args.camera_from_probe_file)
        cal = solve(p_image, p_camera, T, args.model, bootstrap=args.bootstrap)
    except SolveInputError as exc:
        print(f"uscal solve: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(cal.to_dict()) if args.json else report(cal))
    return 0


def _cmd_sim(args: argparse.Namespace) -> int:
    from uscal.daemon.runner import run_sim

    base = load_config(args.config) if args.config else Config()
    config = base  # run_sim puts every backend on the simulated rig
    if args.seed is not None:
        config = config.replace("sim", seed=args.seed)
    config = config.replace("zenoh", listen=args.listen or ["tcp/127.0.0.1:7447"])
    if args.rig_id:
        config = config.replace("rig", id=args.rig_id)
    if args.points < 3:
        raise ConfigError(f"--points {args.points}: at least 3 pairs are needed")
    config = config.replace(
        "session", points=args.points, min_points=min(config.session.min_points, args.points)
    )
    return asyncio.run(run_sim(config, args.points, args.serve, args.state_dir, args.json))


def _cmd_run(args: argparse.Namespace) -> int:
    from uscal.daemon.runner import run_hardware

    return asyncio.run(run_hardware(load_config(args.config)))


def _cmd_mcu(args: argparse.Namespace) -> int:
    if args.mcu_command == "monitor":
        from uscal.firmware_bridge.monitor import monitor

        with contextlib.suppress(KeyboardInterrupt):
            asyncio.run(monitor(args.port, sys.stdout, args.heartbeats, args.seconds))
        return 0
    from uscal.firmware_bridge.flash import FlashError, flash

    try:
        flash(args.port, sys.stdout, args.dry_run)
    except FlashError as exc:
        print(f"uscal mcu flash: {exc}", file=sys.stderr)
        return 4
    return 0


def _cmd_certs(args: argparse.Namespace) -> int:
    import re

    from uscal.daemon.certs import init_certs

    bad = [n for n in [args.rig_id, *args.robot] if not re.fullmatch(r"[a-z0-9_-]{1,32}", n)]
    if bad:
        print(f"uscal certs init: use a-z, 0-9, '-', '_' in names: {bad}", file=sys.stderr)
        return 2
    if args.directory.exists() and any(args.directory.iterdir()):
        print(
            f"uscal certs init: {args.directory} is not empty: keys are never overwritten",
            file=sys.stderr,
        )
        return 2
    issued = init_certs(
        args.directory, args.rig_id, args.robot, args.host or ["localhost"], args.port
    )
    print(f"wrote {issued.directory}: ca.pem (give it to every robot), daemon and robot keys")
    print(f'daemon: set [zenoh] config_file = "{issued.daemon_config}"')
    for name, path in issued.robot_configs.items():
        print(f'robot {name}: zenoh.Config.from_file("{path}") with robot-{name}.key/.pem')
    return 0


def _cmd_hash_pin(args: argparse.Namespace) -> int:
    import getpass

    from uscal.daemon.pin import hash_pin

    if args.stdin:
        pin = sys.stdin.readline().strip()
    else:
        pin = getpass.getpass("service PIN: ")
        if getpass.getpass("again: ") != pin:
            print("uscal console hash-pin: the PINs differ", file=sys.stderr)
            return 2
    if len(pin) < 4 or not pin.isascii() or not pin.isprintable():
        print("uscal console hash-pin: use at least 4 printable ASCII characters", file=sys.stderr)
        return 2
    print(f'pin_hash = "{hash_pin(pin)}"  # [console] in the config')
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    _setup_logging(args.verbose)
    try:
        if args.command == "solve":
            return _cmd_solve(args)
        if args.command == "sim":
            return _cmd_sim(args)
        if args.command == "mcu":
            return _cmd_mcu(args)
        if args.command == "console":
            return _cmd_hash_pin(args)
        if args.command == "certs":
            return _cmd_certs(args)
        if args.command == "needle":
            from uscal.models.needle.cli import run as needle

            return needle(args.images, args.model, args.insertion, args.json, sys.stdout)
        if args.command == "run":
            return _cmd_run(args)
        if args.command == "watch":
            from uscal.daemon.watch import watch

            return watch(
                args.connect or ["tcp/127.0.0.1:7447"], args.rig_id, args.count, args.timeout
            )
        if args.command == "bench":
            from uscal.daemon import bench

            if args.what == "fuzz":
                print(bench.bench_fuzz(args.out, args.frames, args.seed))
            elif args.what == "marker":
                print(bench.bench_marker(args.out, args.positions))
            elif args.what == "needle":
                print(bench.bench_needle(args.out, args.images))
            elif args.what == "soak":
                print(bench.bench_soak(args.out, args.calibrations))
            elif args.what == "faults":
                print(bench.bench_faults(args.out, args.kills, args.seed))
            elif args.what == "recovery":
                print(bench.bench_recovery(args.out))
            elif args.what == "console-fuzz":
                print(bench.bench_console_fuzz(args.out, args.lines, args.seed))
            else:
                print(bench.bench_solve(args.out))
            return 0
    except ConfigError as exc:
        print(f"uscal: config error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:
        from uscal.daemon.capture.frames import CaptureError
        from uscal.daemon.geometry import GeometryError
        from uscal.daemon.signing import SigningKeyError
        from uscal.daemon.store import StoreError
        from uscal.models.needle.infer import ModelError

        errors = (CaptureError, GeometryError, StoreError, ModelError, SigningKeyError)
        if isinstance(exc, errors):
            print(f"uscal: {exc}", file=sys.stderr)
            return 3
        raise
    return 1


if __name__ == "__main__":
    sys.exit(main())
