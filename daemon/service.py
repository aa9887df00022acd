"""The daemon: one asyncio loop that owns all state and sequences a calibration.

MCU events arrive from the link; captures run the camera and the US grabber in worker
threads; pairs are committed to SQLite before they are acknowledged; the solve runs in a
worker thread; the result is published or refused against the configured limits.

States: idle -> collecting (-> capturing) -> solving -> published -> idle, and fault while a
device the next step needs is missing. A refused solve is an event, not a state: the session
returns to collecting with the outlier points dropped, so the operator can retake exactly
those (DESIGN.md's `rejected -> idle` would make the operator start over).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import re
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from uscal.daemon import __version__, signing
from uscal.daemon.calibration import Calibration, SolveInputError, solve
from uscal.daemon.calibration.limits import quality_problems
from uscal.daemon.calibration.solve import image_spread
from uscal.daemon.capture.frames import CaptureError, DepthColourFrame
from uscal.daemon.capture.ultrasound import check_feed, crop_average
from uscal.daemon.config import Config
from uscal.daemon.geometry import GeometryError, RigGeometry
from uscal.daemon.memory import tune_malloc
from uscal.daemon.notify import Notifier
from uscal.daemon.payload import STATUS_SCHEMA, calibration_payload, event, new_calibration_id
from uscal.daemon.publish import Publisher
from uscal.daemon.store import Store, StoreError
from uscal.daemon.vision.marker import MarkerError, locate
from uscal.firmware_bridge.firmware import messages as m
from uscal.firmware_bridge.link import LinkState, McuEvent, McuLink
from uscal.firmware_bridge.protocol import Message
from uscal.models.needle.infer import load_detector

log = logging.getLogger("uscal.daemon")


class State(StrEnum):
    IDLE = "idle"
    COLLECTING = "collecting"
    CAPTURING = "capturing"
    SOLVING = "solving"
    PUBLISHED = "published"
    FAULT = "fault"


class DepthCamera(Protocol):
    def grab(self, count: int) -> list[DepthColourFrame]: ...
    def check(self) -> None: ...
    def get_status(self) -> dict[str, object]: ...


class UltrasoundSource(Protocol):
    def grab(self, count: int) -> list[NDArray[np.uint8]]: ...
    def check(self) -> None: ...
    def get_status(self) -> dict[str, object]: ...


CAPTURE_DEVICES = ("mcu", "camera", "ultrasound")  # a capture needs all of them
RIG_ID = re.compile(r"[a-z0-9_-]{1,32}")
MCU_START_S = 3.0  # a rig board not up this long after start is a fault
# Blocking work (grabs, device checks, the needle model, the solve, the console's PIN hash)
# runs on this many threads: a capture, a device check and a PIN check at the same time.
WORKER_THREADS = 3


class Rejection(Exception):
    """A capture step failed; the message tells the operator what to do."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code


@dataclass
class SessionState:
    id: int
    holes: tuple[int, int]
    target: int
    pair_ids: list[int] = field(default_factory=list)


class Daemon:
    def __init__(
        self,
        config: Config,
        geometry: RigGeometry,
        camera: DepthCamera,
        ultrasound: UltrasoundSource,
        store: Store,
        publisher: Publisher,
        extent: tuple[float, float, float, float] | None = None,
    ) -> None:
        self.malloc = tune_malloc()  # before Zenoh, the model and the workers start threads
        self.config = config
        self.geometry = geometry
        self.camera = camera
        self.ultrasound = ultrasound
        self.store = store
        self.publisher = publisher
        self.extent = extent
        self.link = McuLink(
            config.mcu.port, self._on_mcu_event, config.mcu.baud, config.mcu.heartbeat_timeout_s
        )
        self.state = State.IDLE
        self.faults: dict[str, str] = {}  # device -> why it is missing; state is FAULT while any
        self.session: SessionState | None = None
        self.holes: tuple[int, int] | None = None
        self.level: int | None = None
        self.last_message = "starting"
        self.last_calibration: dict[str, Any] | None = store.current()
        self.signing_key = signing.load_or_create(config.store.signing_key_path)
        self._level_changed = asyncio.Event()
        self.pump_fault: str | None = None
        self._busy = False
        self._tasks: set[asyncio.Task[None]] = set()
        self.listeners: list[Callable[[dict[str, Any]], None]] = []  # e.g. the console
        self.started = time.time()
        self.notifier = Notifier()
        self.stopping = False
        # The needle model loads here, before READY=1: a bad model file stops start-up.
        self.detector = load_detector(config.ultrasound.detector, config.ultrasound.model_threads)

    # -- lifecycle ---------------------------------------------------------------------------
    async def run(self, stop: asyncio.Event) -> None:
        # A bounded pool: the thread count settles instead of creeping up with each overlap.
        asyncio.get_running_loop().set_default_executor(
            ThreadPoolExecutor(WORKER_THREADS, thread_name_prefix="uscal-worker")
        )
        self.publisher.open()
        if self.last_calibration is not None:
            self.publisher.set_current(self.last_calibration, announce=True)
        self._resume_interrupted()
        self._check_free_space()
        await self._check_devices(("camera", "ultrasound"))
        link_task = asyncio.create_task(self.link.run(), name="mcu-link")
        status_task = asyncio.create_task(self._status_loop(), name="status")
        watchdog_task = asyncio.create_task(self.notifier.watchdog(), name="watchdog")
        log.info("uscal %s up: rig %s, state %s", __version__, self.config.rig.id, self.state)
        # Config, store and Zenoh are up (a missing camera or board is a fault, not a failure).
        self.notifier.ready(self.status_line())
        try:
            await stop.wait()
        finally:
            self.stopping = True  # the link closing now is the shutdown, not a fault
            self.notifier.stopping()
            tasks = (link_task, status_task, watchdog_task, *self._tasks)
            for task in tasks:
                task.cancel()
            for task in tasks:
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await task
            self.publisher.close()

    def _resume_interrupted(self) -> None:
        for sid, cam_hole, probe_hole, target in self.store.open_sessions():
            pairs = self.store.pairs(sid)
            self.session = SessionState(sid, (cam_hole, probe_hole), target, [p.id for p in pairs])
            self._settle(State.COLLECTING)
            self._say(
                "resumed",
                f"resumed session {sid} with {len(pairs)}/{target} pairs "
                "(capture to go on, abort to drop it)",
            )

    # -- status ----------------------------------------------------------------------------
    def get_status(self) -> dict[str, Any]:
        s = self.session
        return {
            "schema": STATUS_SCHEMA,
            "rig_id": self.config.rig.id,
            "state": str(self.state),
            "progress": None if s is None else {"pairs": len(s.pair_ids), "target": s.target},
            "message": self.last_message,
            "faults": dict(self.faults),
            "current_calibration": None
            if self.last_calibration is None
            else self.last_calibration["id"],
            "holes": None
            if self.holes is None
            else {"camera": self.holes[0], "probe": self.holes[1]},
            "water": None if self.level is None else m.LEVEL_NAMES[self.level],
            "hardware": {
                "mcu": self.link.get_status(),
                "camera": self.camera.get_status(),
                "ultrasound": self.ultrasound.get_status(),
                "zenoh": self.publisher.get_status(),
            },
            "signing_key_id": signing.key_id(self.signing_key.public_key()),
            "uptime_s": time.time() - self.started,
            "version": __version__,
        }

    def status_line(self) -> str:
        """One line for systemd's STATUS= and `systemctl status`."""
        s = self.session
        line = str(self.state)
        if s is not None:
            line += f" {len(s.pair_ids)}/{s.target}"
        if self.faults:
            line += " (" + "; ".join(f"{d}: {why}" for d, why in self.faults.items())[:200] + ")"
        cal = self.last_calibration
        return line + f", current {cal['id'] if cal else 'none'}"

    async def _status_loop(self) -> None:
        while True:
            self.publisher.status(self.get_status())
            self.notifier.status(self.status_line())
            await asyncio.sleep(self.config.zenoh.status_period_s)
            self._check_free_space()
            await self._check_devices(
                tuple(d for d in ("camera", "ultrasound") if d in self.faults)
            )
            never_connected = not self.link.connected and self.link.hello is None
            if never_connected and time.time() - self.started > MCU_START_S:
                self._set_fault("mcu", self.link.last_error or "the rig board has not said HELLO")

    # -- faults ----------------------------------------------------------------------------
    def _settle(self, state: State) -> None:
        """Go to `state`, or stay in FAULT while a device is missing."""
        self.state = State.FAULT if self.faults else state

    def _resting_state(self) -> State:
        return State.COLLECTING if self.session else State.IDLE

    def _set_fault(self, device: str, reason: str) -> None:
        new = device not in self.faults
        self.faults[device] = reason
        self.state = State.FAULT
        if new:
            self._say("fault", f"{device}: {reason}", device=device)
            self.spawn(self._led(m.LED_FAULT))

    def _clear_fault(self, device: str, message: str) -> None:
        if self.faults.pop(device, None) is None:
            return
        if not self.faults and not self._busy:  # a running capture or solve settles itself
            self.state = self._resting_state()
            self.spawn(self._led(m.LED_OK if self.session else m.LED_IDLE))
        self._say("recovered", message, device=device)

    async def _check_devices(self, devices: tuple[str, ...]) -> None:
        """Try each device; a missing one is a fault, a returned one clears its fault."""
        for name in devices:
            device: DepthCamera | UltrasoundSource = (
                self.camera if name == "camera" else self.ultrasound
            )
            try:
                await asyncio.to_thread(device.check)
            except CaptureError as exc:
                self._set_fault(name, str(exc))
            else:
                self._clear_fault(name, f"{name} is back")

    def _check_free_space(self) -> None:
        """Too little free space for the state directory is the store's fault: no new session
        starts (an open one may still finish), the current calibration is still served."""
        where = self.store.path.parent
        need_mb = self.config.store.min_free_mb
        try:
            free_mb = self.store.free_bytes() / 1e6
        except OSError as exc:
            self._set_fault("store", f"cannot read the free space of {where}: {exc}")
            return
        if free_mb < need_mb:
            self._set_fault(
                "store",
                f"only {free_mb:.1f} MB free for {where} (at least {need_mb:g} MB needed): "
                "free space there; new sessions are refused, the current calibration is still "
                "served",
            )
        else:
            self._clear_fault("store", f"{free_mb:.0f} MB free for {where}: sessions can start")

    def _say(self, kind: str, message: str, **fields: Any) -> None:
        self.last_message = message
        (log.warning if kind in ("rejected", "fault") else log.info)(
            "%s: %s", kind, message, extra={"USCAL_EVENT": kind, "USCAL_STATE": str(self.state)}
        )
        ev = event(kind, message, state=str(self.state), **fields)
        self.publisher.event(ev)
        for listener in self.listeners:
            listener(ev)

    # -- MCU events ------------------------------------------------------------------------
    def _on_mcu_event(self, ev: McuEvent) -> None:
        if isinstance(ev, LinkState):
            if ev.up:
                self.spawn(self.link.command(m.REQUEST_STATE))
                self.spawn(self._led(m.LED_OK if self.session else m.LED_IDLE))
                self._say("mcu", f"rig board connected ({ev.reason})")
                self._clear_fault("mcu", "rig board is back")
            elif not self.stopping:
                self._set_fault("mcu", f"rig board lost: {ev.reason}")
                self._level_changed.set()  # a capture waiting on the water level stops now
            return
        assert isinstance(ev, Message)
        if ev.type == m.BRACKET:
            self._on_holes((ev.fields[0], ev.fields[1]))
        elif ev.type == m.LEVEL:
            self.level = ev.fields[0]
            self._level_changed.set()
        elif ev.type == m.BUTTON:
            self._on_button(ev.fields[0], ev.fields[1])
        elif ev.type == m.PUMP_STATE and ev.fields[1] in (
            m.PUMP_REASON_HOST_SILENT,
            m.PUMP_REASON_TIMEOUT,
        ):
            self.pump_fault = m.PUMP_REASON_NAMES[ev.fields[1]]
            self._level_changed.set()
            self._say("fault", f"the MCU stopped the pump ({self.pump_fault})")

    def _on_holes(self, holes: tuple[int, int]) -> None:
        old, self.holes = self.holes, holes
        if self.session is not None and holes != self.session.holes:
            self._say(
                "rejected",
                f"bracket moved from holes {self.session.holes} to {holes}: the session's "
                "points were taken under another transform; move it back or abort",
            )
        elif old != holes:
            log.info("bracket holes: camera %d, probe %d", *holes)

    def _on_button(self, button: int, press: int) -> None:
        name = m.BUTTON_NAMES[button] if button < len(m.BUTTON_NAMES) else str(button)
        log.info("button %s (%s press)", name, m.PRESS_NAMES.get(press, press))
        if button == m.BUTTON_ABORT or press == m.PRESS_VERY_LONG:
            self.abort("aborted by the operator")
        elif press == m.PRESS_LONG:
            self.spawn(self.finish())
        elif button == m.BUTTON_CALIBRATE:
            self.start_session()
        elif button == m.BUTTON_CAPTURE:
            self.spawn(self.capture())

    def spawn(self, coro: Any) -> None:
        task = asyncio.get_running_loop().create_task(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _led(self, pattern: int) -> None:
        await self.link.command(m.LED, pattern)

    # -- session ---------------------------------------------------------------------------
    def _refuse(self, message: str) -> bool:
        self._say("rejected", message)
        self.spawn(self._led(m.LED_ERROR))
        return False

    def start_session(self) -> bool:
        if self.session is not None:
            return self._refuse(
                f"a session is already open ({len(self.session.pair_ids)} "
                "pairs): capture, finish with a long press, or abort"
            )
        if self.holes is None or m.HOLE_NONE in self.holes:
            return self._refuse("bracket holes unknown: seat both brackets in a hole")
        try:
            self.geometry.T_camera_from_probe(*self.holes)
        except GeometryError as exc:
            return self._refuse(str(exc))
        if "store" in self.faults:
            return self._refuse(f"no new session: {self.faults['store']}")
        target = self.config.session.points
        try:
            sid = self.store.open_session(self.holes[0], self.holes[1], target)
        except StoreError as exc:
            return self._refuse(f"no new session: {exc}")
        self.session = SessionState(sid, self.holes, target)
        self._settle(State.COLLECTING)
        self.spawn(self._led(m.LED_OK))
        self._say("session", f"session {sid} started: collecting 0/{target}")
        return True

    def abort(self, reason: str) -> None:
        if self.session is None:
            return
        try:
            self.store.close_session(self.session.id, "aborted", reason)
        except StoreError as exc:
            self._refuse(f"{exc}: session {self.session.id} stays open; free space and abort again")
            return
        self._say("aborted", f"session {self.session.id} aborted: {reason}")
        self.session = None
        self._settle(State.IDLE)
        self.spawn(self._led(m.LED_IDLE))

    async def _set_pump_and_wait(self, cmd: int, level: int, timeout: float, what: str) -> None:
        if self.level == level:
            return
        self.pump_fault = None
        if not await self.link.command(m.PUMP, cmd):
            raise Rejection(
                "mcu",
                f"the rig board did not acknowledge the {what} command: check the MCU link (hw)",
            )
        deadline = time.monotonic() + timeout
        while self.level != level:
            self._level_changed.clear()
            if not self.link.connected:
                raise Rejection(
                    "mcu",
                    f"the rig board was lost while the sink should {what} (its firmware stops "
                    "the pump): reconnect it and capture again",
                )
            if self.pump_fault is not None:
                raise Rejection(
                    "water",
                    f"the MCU stopped the pump ({self.pump_fault}) before "
                    f"the sink could {what}: check the pump and level sensor",
                )
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                await self.link.command(m.PUMP, m.PUMP_STOP)
                raise Rejection(
                    "water",
                    f"the sink did not {what} within {timeout:.0f} s: "
                    "check the pump, hoses and level sensor",
                )
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._level_changed.wait(), remaining)

    async def capture(self) -> None:
        s = self.session
        if s is None:
            self._refuse("no session open: press CALIBRATE first")
            return
        if self._busy:
            self._refuse("a capture or solve is running: wait for the LED")
            return
        missing = [f"{d}: {self.faults[d]}" for d in CAPTURE_DEVICES if d in self.faults]
        if missing:
            self._refuse("cannot capture, hardware missing: " + "; ".join(missing))
            return
        if self.holes != s.holes:
            self._refuse(
                f"bracket in holes {self.holes}, session taken at {s.holes}: move it back or abort"
            )
            return
        self._busy = True
        self.state = State.CAPTURING
        await self._led(m.LED_BUSY)
        try:
            pid, p_image, p_camera = await self._capture_pair(s)
        except Rejection as exc:
            self._settle(State.COLLECTING)
            self._say("rejected", str(exc), code=exc.code)
            await self._led(m.LED_FAULT if self.faults else m.LED_ERROR)
            return
        finally:
            self._busy = False
        s.pair_ids.append(pid)
        self._settle(State.COLLECTING)
        self._say(
            "captured",
            f"pair {len(s.pair_ids)}/{s.target} stored: image "
            f"({p_image[0]:.1f}, {p_image[1]:.1f}) px, camera "
            f"({p_camera[0]:.1f}, {p_camera[1]:.1f}, {p_camera[2]:.1f}) mm",
            pair_id=pid,
        )
        await self._led(m.LED_OK)
        if len(s.pair_ids) >= s.target:
            await self.finish()

    async def _capture_pair(
        self, s: SessionState
    ) -> tuple[int, tuple[float, float], tuple[float, float, float]]:
        p_image, p_camera, detail = await self._measure()
        self._check_new_point(s, p_image, p_camera)
        try:
            pid = self.store.add_pair(s.id, p_image, p_camera, detail)
        except StoreError as exc:
            raise Rejection("store", f"{exc}: the pair was not stored") from exc
        return pid, p_image, p_camera

    async def _measure(
        self,
    ) -> tuple[tuple[float, float], tuple[float, float, float], dict[str, Any]]:
        """One needle position: drain, marker in the camera, fill, tip in the US image."""
        cfg = self.config
        await self._set_pump_and_wait(
            m.PUMP_DRAIN, m.LEVEL_DRY, cfg.session.drain_timeout_s, "drain"
        )
        if self.level != m.LEVEL_DRY:
            raise Rejection("water", "water in the sink: drain it before the camera capture")
        try:
            frames = await asyncio.to_thread(self.camera.grab, cfg.camera.frames)
            fix = locate(frames, cfg.marker)
        except MarkerError as exc:
            raise Rejection(exc.code, str(exc)) from exc
        except CaptureError as exc:
            self._set_fault("camera", str(exc))
            raise Rejection("camera", str(exc)) from exc
        await self._set_pump_and_wait(m.PUMP_FILL, m.LEVEL_FULL, cfg.session.fill_timeout_s, "fill")
        try:
            grabbed = await asyncio.to_thread(self.ultrasound.grab, cfg.ultrasound.frames)
        except CaptureError as exc:
            self._set_fault("ultrasound", str(exc))
            raise Rejection("ultrasound", str(exc)) from exc
        try:
            check_feed(grabbed)
            image = crop_average(grabbed, cfg.ultrasound.crop)
        except CaptureError as exc:
            raise Rejection("us_feed", str(exc)) from exc
        tip = await asyncio.to_thread(self.detector.find_tip, image, cfg.ultrasound.insertion)
        if not tip.found or tip.tip is None:
            raise Rejection("no_needle", f"needle not found in the US image: {tip.reason}")
        ou, ov = cfg.ultrasound.origin_px
        p_image = (tip.tip[0] - ou, tip.tip[1] - ov)
        p_camera = (float(fix.p_camera[0]), float(fix.p_camera[1]), float(fix.p_camera[2]))
        detail = {
            "marker_px": fix.pixel,
            "depth_pixels": fix.depth_pixels,
            "marker_spread_mm": fix.spread_mm,
            "tip_confidence": tip.confidence,
            "direction": tip.direction,
        }
        return p_image, p_camera, detail

    def _check_new_point(
        self, s: SessionState, p_image: tuple[float, float], p_camera: tuple[float, float, float]
    ) -> None:
        pairs = self.store.pairs(s.id)
        if not pairs:
            return
        cams = np.array([[p.x, p.y, p.z] for p in pairs])
        nearest = float(np.linalg.norm(cams - np.array(p_camera), axis=1).min())
        if nearest < self.config.session.duplicate_mm:
            raise Rejection(
                "duplicate",
                f"needle tip only {nearest:.1f} mm from a stored point: "
                "move the needle to a new position",
            )
        if len(pairs) >= 2:
            imgs = np.array([[p.u, p.v] for p in pairs] + [list(p_image)])
            spread, _ = image_spread(imgs)
            if spread < self.config.quality.min_spread:
                raise Rejection(
                    "collinear",
                    "the point lies on a line with the others: "
                    "move the needle off that line (another angle)",
                )

    async def verify(self) -> dict[str, Any] | None:
        """Drift check: measure one point and compare it with the current calibration."""
        cal = self.last_calibration
        if cal is None:
            self._refuse("no calibration to verify: calibrate first")
            return None
        if self._busy:
            self._refuse("busy: wait for the running capture or solve")
            return None
        missing = [f"{d}: {self.faults[d]}" for d in CAPTURE_DEVICES if d in self.faults]
        if missing or self.holes is None or m.HOLE_NONE in self.holes:
            self._refuse("cannot verify: " + ("; ".join(missing) or "bracket holes unknown"))
            return None
        self._busy = True
        await self._led(m.LED_BUSY)
        try:
            p_image, p_camera, _ = await self._measure()
        except Rejection as exc:
            self._say("rejected", f"verify: {exc}", code=exc.code)
            await self._led(m.LED_FAULT if self.faults else m.LED_ERROR)
            return None
        finally:
            self._busy = False
            if self.state == State.FAULT:  # a fault that cleared while it measured
                self._settle(self._resting_state())
        # The bracket may sit in other holes than at calibration: use today's T_camera_from_probe.
        T_camera_from_image = self.geometry.T_camera_from_probe(*self.holes) @ np.array(
            cal["T_probe_from_image"]
        )
        predicted = T_camera_from_image @ np.array([p_image[0], p_image[1], 1.0])
        error = float(np.linalg.norm(predicted[:3] - np.array(p_camera)))
        result = {"calibration": cal["id"], "error_mm": error, "p_image": p_image}
        limit = self.config.quality.max_tre_mm
        verdict = "within" if error <= limit else "OUTSIDE"
        self._say(
            "verified",
            f"verify against {cal['id']}: {error:.2f} mm at image ({p_image[0]:.1f}, "
            f"{p_image[1]:.1f}) px, {verdict} the {limit:.2f} mm limit",
            **result,
        )
        await self._led(m.LED_OK if error <= limit else m.LED_ERROR)
        return result

    def rollback(self, cal_id: str, who: str) -> bool:
        """Make an earlier calibration current again: explicit, logged, published."""
        if self._busy:
            return self._refuse("busy: wait for the running capture or solve")
        try:
            payload = self.store.set_current(cal_id, f"rollback by {who}")
        except StoreError as exc:
            return self._refuse(str(exc))
        before = self.last_calibration["id"] if self.last_calibration else None
        self.last_calibration = payload
        self.publisher.set_current(payload)
        self._say("rollback", f"current calibration is now {cal_id} (was {before}), by {who}")
        return True

    def set_rig_id(self, rig_id: str) -> bool:
        """Rename the rig: kept in the store, Zenoh keys move to uscal/<rig_id>/..."""
        if not RIG_ID.fullmatch(rig_id):
            return self._refuse(f"rig id {rig_id!r}: use 1-32 of a-z, 0-9, '-' and '_'")
        try:
            self.store.set_setting("rig_id", rig_id)
        except StoreError as exc:
            return self._refuse(f"rig id not changed: {exc}")
        old = self.config.rig.id
        self.config = self.config.replace("rig", id=rig_id)
        self.publisher.close()
        self.publisher = Publisher(self.config.zenoh, rig_id, self.store.calibration)
        self.publisher.open()
        if self.last_calibration is not None:
            self.publisher.set_current(self.last_calibration)
        self._say("rig_id", f"rig id changed from {old} to {rig_id}: keys now uscal/{rig_id}/")
        return True

    async def finish(self) -> None:
        s = self.session
        if s is None:
            self._refuse("no session open")
            return
        if self._busy:
            self._refuse("a capture or solve is running: wait for the LED")
            return
        if len(s.pair_ids) < self.config.session.min_points:
            self._refuse(
                f"{len(s.pair_ids)} pairs, need at least "
                f"{self.config.session.min_points} to solve: capture more"
            )
            return
        self.state = State.SOLVING
        self._busy = True  # captures, verify and rollback wait, whatever state a fault shows
        try:
            await self._led(m.LED_BUSY)  # the operator sees the solve: busy, then done or error
            await self._solve_and_publish(s)
        finally:
            self._busy = False

    async def _solve_and_publish(self, s: SessionState) -> None:
        pairs = self.store.pairs(s.id)
        T_cp = self.geometry.T_camera_from_probe(*s.holes)
        q = self.config.quality
        try:
            cal: Calibration = await asyncio.to_thread(
                solve,
                [[p.u, p.v] for p in pairs],
                [[p.x, p.y, p.z] for p in pairs],
                T_cp,
                q.model,
                bootstrap=q.bootstrap,
                extent=self.extent,
            )
        except SolveInputError as exc:
            self._settle(State.COLLECTING)
            self._refuse(f"cannot solve: {exc}")
            return
        problems = quality_problems(cal, q, [p.id for p in pairs])
        if problems:
            self._settle(State.COLLECTING)
            drop = [pairs[i].id for i in cal.outliers]
            try:
                self.store.discard_pairs(drop)
            except StoreError as exc:
                self._refuse(f"calibration refused ({'; '.join(problems)}), and {exc}")
                return
            s.pair_ids = [pid for pid in s.pair_ids if pid not in drop]
            self._say(
                "rejected",
                "calibration refused: " + "; ".join(problems),
                retake=drop,  # pair ids: capture these positions again
                tre_mm=cal.tre_mm,
            )
            await self._led(m.LED_ERROR)
            return
        cal_id = new_calibration_id()
        payload = signing.sign(
            calibration_payload(
                cal,
                cal_id,
                self.config.rig.id,
                s.holes,
                self.config.ultrasound.detector,
                [p.id for p in pairs],
            ),
            self.signing_key,
        )
        try:
            self.store.add_calibration(cal_id, s.id, payload)
        except StoreError as exc:
            self._settle(State.COLLECTING)
            self._refuse(
                f"{exc}: calibration {cal_id} was not stored, so it is not published; "
                "the session's pairs are kept: free space, then finish again"
            )
            return
        self.session = None
        self.last_calibration = payload
        self.publisher.set_current(payload)
        self.state = State.PUBLISHED
        self._say(
            "published",
            f"calibration {cal_id} published: {cal.model}, TRE "
            f"{cal.tre_mm:.2f} mm, leave-one-out TRE {cal.loo_tre_mm or 0:.2f} mm",
            calibration=cal_id,
        )
        await self._led(m.LED_DONE)
        self._settle(State.IDLE)
