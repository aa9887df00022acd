"""The daemon's configuration: one TOML file, validated on load into typed dataclasses.

Every key is declared here with its type and range; an unknown key, a wrong type or an
out-of-range value raises :class:`ConfigError` naming the file, the key and the reason, so
start-up stops before anything touches hardware.
"""

from __future__ import annotations

import dataclasses
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


class ConfigError(ValueError):
    """A configuration file that cannot be used, with the file, key and reason."""


def _opt(
    default: Any,
    *,
    lo: float | None = None,
    hi: float | None = None,
    choices: tuple[str, ...] | None = None,
    length: int | None = None,
    doc: str = "",
) -> Any:
    meta = {"lo": lo, "hi": hi, "choices": choices, "length": length, "doc": doc}
    if isinstance(default, list):
        return field(default_factory=lambda: list(default), metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class RigConfig:
    id: str = _opt("rig-01", doc="rig id, part of every Zenoh key")
    geometry: str = _opt("", doc="rig geometry TOML; empty: the simulated rig's own")


@dataclass(frozen=True)
class StoreConfig:
    path: str = _opt("/var/lib/uscal/uscal.db")
    signing_key: str = _opt("", doc="Ed25519 key file; empty: signing.key beside the database")
    min_free_mb: float = _opt(
        16.0, lo=0.0, hi=1e6, doc="below this free space new sessions are refused (a fault)"
    )

    @property
    def signing_key_path(self) -> Path:
        return (
            Path(self.signing_key) if self.signing_key else Path(self.path).parent / "signing.key"
        )


@dataclass(frozen=True)
class ZenohConfig:
    mode: str = _opt("peer", choices=("peer", "client"))
    listen: list[str] = _opt([])
    connect: list[str] = _opt([])
    multicast_scouting: bool = _opt(False)
    status_period_s: float = _opt(1.0, lo=0.05, hi=60.0)
    config_file: str = _opt(
        "",
        doc="Zenoh JSON5 config (TLS, access control: `uscal certs init`); replaces the above",
    )


@dataclass(frozen=True)
class McuConfig:
    port: str = _opt("/dev/uscal-mcu", doc="serial device (a udev name is best)")
    baud: int = _opt(115200, lo=1200, hi=4_000_000)
    heartbeat_timeout_s: float = _opt(2.0, lo=0.2, hi=60.0)


@dataclass(frozen=True)
class CameraConfig:
    backend: str = _opt("realsense", choices=("realsense", "oak", "sim"))
    serial: str = _opt("")
    width: int = _opt(640, lo=160, hi=1920)
    height: int = _opt(480, lo=120, hi=1080)
    fps: int = _opt(30, lo=1, hi=90)
    frames: int = _opt(5, lo=1, hi=60, doc="frames averaged per capture")
    preset: str = _opt("high_accuracy", choices=("high_accuracy", "high_density", "default"))
    # Off by default, as measured through librealsense on a 2 mm marker at 330-380 mm: the
    # spatial filter flattens the marker's dome (+1.5 mm in depth), the temporal filter's
    # integer output pulls it nearer (-0.9 to -1.2 mm); averaging the frames does not.
    spatial_filter: bool = _opt(False)
    temporal_filter: bool = _opt(False)
    hole_filling: bool = _opt(False, doc="fills holes with neighbours: off, it invents depth")
    discard_frames: int = _opt(3, lo=0, hi=300, doc="frames dropped before each capture")
    timeout_s: float = _opt(2.0, lo=0.1, hi=30.0, doc="no frame this long: camera lost")


@dataclass(frozen=True)
class MarkerConfig:
    hsv_low: list[int] = _opt([40, 90, 90], lo=0, hi=255, length=3)
    hsv_high: list[int] = _opt([85, 255, 255], lo=0, hi=255, length=3)
    min_area_px: int = _opt(8, lo=1, hi=100_000)
    max_area_px: int = _opt(3000, lo=1, hi=1_000_000)
    radius_mm: float = _opt(1.5, lo=0.0, hi=20.0, doc="marker radius: surface to tip centre")
    min_depth_pixels: int = _opt(5, lo=1, hi=10_000)
    min_range_mm: float = _opt(150.0, lo=10.0, hi=5000.0)
    max_range_mm: float = _opt(900.0, lo=10.0, hi=5000.0)


@dataclass(frozen=True)
class UltrasoundConfig:
    backend: str = _opt("uvc", choices=("uvc", "sim"))
    device: str = _opt("/dev/uscal-grabber")
    width: int = _opt(640, lo=64, hi=3840)
    height: int = _opt(480, lo=64, hi=2160)
    fps: int = _opt(30, lo=1, hi=120)
    crop: list[int] = _opt([0, 0, 0, 0], lo=0, hi=10_000, length=4, doc="x, y, w, h; 0 w: all")
    origin_px: list[float] = _opt([0.0, 0.0], lo=-10_000, hi=10_000, length=2)
    frames: int = _opt(3, lo=1, hi=60)
    insertion: str = _opt("auto", choices=("left", "right", "auto"))
    detector: str = _opt("int8", choices=("int8", "fp32", "classical"), doc="needle tip finder")
    model_threads: int = _opt(1, lo=1, hi=16, doc="onnxruntime threads for the needle model")


@dataclass(frozen=True)
class SessionConfig:
    points: int = _opt(10, lo=3, hi=1000, doc="pairs after which the daemon solves")
    min_points: int = _opt(6, lo=3, hi=1000, doc="fewest pairs a long press may solve with")
    duplicate_mm: float = _opt(2.0, lo=0.0, hi=100.0)
    drain_timeout_s: float = _opt(90.0, lo=0.1, hi=3600.0)
    fill_timeout_s: float = _opt(90.0, lo=0.1, hi=3600.0)


@dataclass(frozen=True)
class QualityConfig:
    model: str = _opt("auto", choices=("affine", "similarity", "anisotropic", "auto"))
    max_tre_mm: float = _opt(2.0, lo=0.01, hi=100.0)
    max_loo_tre_mm: float = _opt(2.5, lo=0.01, hi=100.0)
    min_spread: float = _opt(0.1, lo=0.0, hi=1.0, doc="minor/major spread of image points")
    bootstrap: int = _opt(200, lo=0, hi=100_000)


@dataclass(frozen=True)
class ConsoleConfig:
    port: str = _opt("/dev/ttyGS0", doc="serial port (USB gadget or UART); empty: no console")
    baud: int = _opt(115200, lo=1200, hi=4_000_000)
    pin_hash: str = _opt("", doc="from `uscal console hash-pin`; empty: writes disabled")
    unlock_s: float = _opt(300.0, lo=0.0, hi=86_400.0, doc="a right PIN unlocks writes this long")
    max_attempts: int = _opt(5, lo=1, hi=100, doc="wrong PINs in a row before a lockout")
    lockout_s: float = _opt(60.0, lo=1.0, hi=86_400.0, doc="first lockout; doubles each time")
    max_lines_per_s: float = _opt(20.0, lo=1.0, hi=10_000.0, doc="faster input is dropped")


@dataclass(frozen=True)
class SimConfig:
    seed: int = _opt(1, lo=0, hi=2**31 - 1)
    pump_s: float = _opt(0.3, lo=0.0, hi=600.0, doc="simulated time to fill or drain the sink")
    depth_noise_mm: float = _opt(0.7, lo=0.0, hi=20.0)
    tip_blur_px: float = _opt(1.2, lo=0.3, hi=10.0)


@dataclass(frozen=True)
class Config:
    rig: RigConfig = field(default_factory=RigConfig)
    store: StoreConfig = field(default_factory=StoreConfig)
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    mcu: McuConfig = field(default_factory=McuConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    marker: MarkerConfig = field(default_factory=MarkerConfig)
    ultrasound: UltrasoundConfig = field(default_factory=UltrasoundConfig)
    session: SessionConfig = field(default_factory=SessionConfig)
    quality: QualityConfig = field(default_factory=QualityConfig)
    console: ConsoleConfig = field(default_factory=ConsoleConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    source: str = ""  # the file this came from, for messages

    def replace(self, section: str, **changes: Any) -> Config:
        """A copy with some keys of one section changed (validated like the file)."""
        merged = dataclasses.asdict(getattr(self, section)) | changes
        return dataclasses.replace(
            self, **{section: _build(type(getattr(self, section)), merged, section, self.source)}
        )


def _check_value(value: Any, hint: Any, meta: dict[str, Any], where: str) -> Any:
    origin = typing.get_origin(hint)
    if origin is list:
        (item_hint,) = typing.get_args(hint)
        if not isinstance(value, list):
            raise ConfigError(f"{where}: expected a list, got {type(value).__name__} {value!r}")
        if meta.get("length") is not None and len(value) != meta["length"]:
            raise ConfigError(f"{where}: expected {meta['length']} items, got {len(value)}")
        return [_check_value(v, item_hint, meta, f"{where}[{i}]") for i, v in enumerate(value)]
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
    elif hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        value = float(value)
        if value != value or value in (float("inf"), float("-inf")):
            raise ConfigError(f"{where}: expected a finite number, got {value!r}")
    elif hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        choices = meta.get("choices")
        if choices and value not in choices:
            raise ConfigError(f"{where}: must be one of {', '.join(choices)}; got {value!r}")
        return value
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None and value < lo:
        raise ConfigError(f"{where}: must be >= {lo}, got {value!r}")
    if hi is not None and value > hi:
        raise ConfigError(f"{where}: must be <= {hi}, got {value!r}")
    return value


def _build(cls: type[Any], data: dict[str, Any], section: str, source: str) -> Any:
    hints = typing.get_type_hints(cls)
    known = {f.name: f for f in dataclasses.fields(cls)}
    values: dict[str, Any] = {}
    for key, value in data.items():
        where = f"{source or '<config>'}: [{section}] {key}"
        if key not in known:
            raise ConfigError(f"{where}: unknown key (known: {', '.join(sorted(known))})")
        values[key] = _check_value(value, hints[key], dict(known[key].metadata), where)
    return cls(**values)


def _section_types() -> dict[str, type[Any]]:
    hints = typing.get_type_hints(Config)
    return {
        f.name: hints[f.name]
        for f in dataclasses.fields(Config)
        if isinstance(hints[f.name], type) and dataclasses.is_dataclass(hints[f.name])
    }


def parse_config(data: dict[str, Any], source: str = "<config>") -> Config:
    """Validate a parsed TOML document into a :class:`Config`."""
    sections = _section_types()
    built: dict[str, Any] = {}
    for name, value in data.items():
        if name not in sections:
            raise ConfigError(f"{source}: [{name}]: unknown section (known: {', '.join(sections)})")
        if not isinstance(value, dict):
            raise ConfigError(f"{source}: {name}: expected a [{name}] table, got {value!r}")
        built[name] = _build(sections[name], value, name, source)
    config = Config(**built, source=source)
    _check_cross_field(config)
    return config


def _check_cross_field(c: Config) -> None:
    src = c.source
    if c.session.min_points > c.session.points:
        raise ConfigError(
            f"{src}: [session] min_points: must be <= points ({c.session.points}), "
            f"got {c.session.min_points}"
        )
    if c.console.pin_hash:
        from uscal.daemon.pin import PinFormatError, parse_hash

        try:
            parse_hash(c.console.pin_hash)
        except PinFormatError as exc:
            raise ConfigError(f"{src}: [console] pin_hash: {exc}") from exc
    if c.marker.min_area_px >= c.marker.max_area_px:
        raise ConfigError(f"{src}: [marker] min_area_px: must be < max_area_px")
    if c.marker.min_range_mm >= c.marker.max_range_mm:
        raise ConfigError(f"{src}: [marker] min_range_mm: must be < max_range_mm")
    if any(lo > hi for lo, hi in zip(c.marker.hsv_low, c.marker.hsv_high, strict=True)):
        raise ConfigError(f"{src}: [marker] hsv_low: each value must be <= hsv_high's")
    if not c.rig.id or any(ch in c.rig.id for ch in "/*$?# "):
        raise ConfigError(
            f"{src}: [rig] id: must be non-empty without '/', '*', '$', '?', '#' or spaces "
            f"(it is part of Zenoh keys); got {c.rig.id!r}"
        )


def load_config(path: str | Path) -> Config:
    """Read and validate a config file; raises :class:`ConfigError` with the reason."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read config: {exc.strerror or exc}") from exc
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from exc
    config = parse_config(data, str(p))
    if config.rig.geometry and not Path(config.rig.geometry).is_absolute():
        rig = dataclasses.replace(config.rig, geometry=str(p.parent / config.rig.geometry))
        config = dataclasses.replace(config, rig=rig)
    return config


SIM_PIN = "1234"  # the simulated rig's service PIN, printed by `uscal sim`


def sim_config(base: Config | None = None, state_dir: Path | None = None) -> Config:
    """The embedded default: every backend simulated, state in `state_dir`."""
    c = base or Config()
    c = dataclasses.replace(
        c,
        camera=dataclasses.replace(c.camera, backend="sim"),
        ultrasound=dataclasses.replace(c.ultrasound, backend="sim"),
    )
    if state_dir is not None:
        store = dataclasses.replace(c.store, path=str(state_dir / "uscal.db"), signing_key="")
        c = dataclasses.replace(c, store=store)
    if not c.console.pin_hash:
        from uscal.daemon.pin import hash_pin

        c = dataclasses.replace(
            c, console=dataclasses.replace(c.console, pin_hash=hash_pin(SIM_PIN))
        )
    return c
