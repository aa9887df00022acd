"""Persistence: one SQLite database (WAL, synchronous=FULL) under the state directory.

Every captured pair is committed before the daemon acknowledges it; sessions survive a
restart; calibrations are immutable rows and "current" is a pointer to one of them.
"""

from __future__ import annotations

import contextlib
import json
import shutil
import sqlite3
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

SCHEMA = """
CREATE TABLE IF NOT EXISTS sessions (
    id INTEGER PRIMARY KEY,
    started REAL NOT NULL,
    ended REAL,
    state TEXT NOT NULL,
    camera_hole INTEGER NOT NULL,
    probe_hole INTEGER NOT NULL,
    target INTEGER NOT NULL,
    outcome TEXT
);
CREATE TABLE IF NOT EXISTS pairs (
    id INTEGER PRIMARY KEY,
    session_id INTEGER NOT NULL REFERENCES sessions(id),
    u REAL NOT NULL, v REAL NOT NULL,
    x REAL NOT NULL, y REAL NOT NULL, z REAL NOT NULL,
    captured REAL NOT NULL,
    discarded INTEGER NOT NULL DEFAULT 0,
    detail TEXT NOT NULL DEFAULT '{}'
);
CREATE TABLE IF NOT EXISTS calibrations (
    id TEXT PRIMARY KEY,
    created REAL NOT NULL,
    session_id INTEGER REFERENCES sessions(id),
    payload TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS current (
    slot INTEGER PRIMARY KEY CHECK (slot = 0),
    calibration_id TEXT NOT NULL REFERENCES calibrations(id)
);
CREATE TABLE IF NOT EXISTS audit (
    id INTEGER PRIMARY KEY,
    time REAL NOT NULL,
    action TEXT NOT NULL,
    detail TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS settings (
    key TEXT PRIMARY KEY,
    value TEXT NOT NULL
);
"""


class StoreError(RuntimeError):
    """The database cannot be opened or written, with the path and the cause."""


def _hint(exc: sqlite3.Error) -> str:
    if getattr(exc, "sqlite_errorcode", None) == sqlite3.SQLITE_FULL:
        return " (the state directory's disk is full: free space there; nothing stored is lost)"
    return ""


@dataclass(frozen=True)
class Pair:
    id: int
    u: float
    v: float
    x: float
    y: float
    z: float


@dataclass(frozen=True)
class HistoryEntry:
    id: str
    created: float
    model: str
    tre_mm: float
    pairs: int
    current: bool


class Store:
    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=FULL")
            self._db.execute("PRAGMA foreign_keys=ON")
            self._db.executescript(SCHEMA)
        except (sqlite3.Error, OSError) as exc:
            raise StoreError(f"cannot open the database {self.path}: {exc}") from exc
        self._lock = threading.Lock()

    def close(self) -> None:
        with self._lock:
            self._db.close()

    def _write(self, sql: str, args: tuple[Any, ...] = ()) -> int:
        with self._lock:
            try:
                cur = self._db.execute(sql, args)
            except sqlite3.Error as exc:
                raise StoreError(f"cannot write to {self.path}: {exc}{_hint(exc)}") from exc
            return int(cur.lastrowid or 0)

    @contextlib.contextmanager
    def _transaction(self, what: str) -> Iterator[sqlite3.Connection]:
        """BEGIN IMMEDIATE ... COMMIT; on any SQLite error roll back and raise StoreError."""
        with self._lock:
            try:
                self._db.execute("BEGIN IMMEDIATE")
                yield self._db
                self._db.execute("COMMIT")
            except sqlite3.Error as exc:
                if self._db.in_transaction:
                    self._db.execute("ROLLBACK")
                raise StoreError(f"cannot {what} in {self.path}: {exc}{_hint(exc)}") from exc
            except BaseException:
                if self._db.in_transaction:
                    self._db.execute("ROLLBACK")
                raise

    def _read(self, sql: str, args: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
        with self._lock:
            try:
                return list(self._db.execute(sql, args).fetchall())
            except sqlite3.Error as exc:
                raise StoreError(f"cannot read {self.path}: {exc}") from exc

    def free_bytes(self) -> int:
        """Free space on the state directory's filesystem, for an unprivileged writer."""
        return shutil.disk_usage(self.path.parent).free

    # -- sessions --------------------------------------------------------------------------
    def open_session(self, camera_hole: int, probe_hole: int, target: int) -> int:
        return self._write(
            "INSERT INTO sessions (started, state, camera_hole, probe_hole, target) "
            "VALUES (?, 'collecting', ?, ?, ?)",
            (time.time(), camera_hole, probe_hole, target),
        )

    def close_session(self, session_id: int, state: str, outcome: str) -> None:
        self._write(
            "UPDATE sessions SET ended = ?, state = ?, outcome = ? WHERE id = ?",
            (time.time(), state, outcome, session_id),
        )

    def open_sessions(self) -> list[tuple[int, int, int, int]]:
        """(id, camera hole, probe hole, target) of sessions a restart interrupted."""
        rows = self._read(
            "SELECT id, camera_hole, probe_hole, target FROM sessions WHERE ended IS NULL"
        )
        return [(int(a), int(b), int(c), int(d)) for a, b, c, d in rows]

    def add_pair(
        self,
        session_id: int,
        p_image: tuple[float, float],
        p_camera: tuple[float, float, float],
        detail: dict[str, Any],
    ) -> int:
        """Commit one pair (durable when this returns) and return its id."""
        return self._write(
            "INSERT INTO pairs (session_id, u, v, x, y, z, captured, detail) "
            "VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
            (session_id, *p_image, *p_camera, time.time(), json.dumps(detail)),
        )

    def discard_pairs(self, pair_ids: list[int]) -> None:
        with self._transaction("discard pairs") as db:
            db.executemany("UPDATE pairs SET discarded = 1 WHERE id = ?", [(p,) for p in pair_ids])

    def pairs(self, session_id: int) -> list[Pair]:
        rows = self._read(
            "SELECT id, u, v, x, y, z FROM pairs WHERE session_id = ? AND discarded = 0 "
            "ORDER BY id",
            (session_id,),
        )
        return [Pair(int(r[0]), *(float(v) for v in r[1:])) for r in rows]

    # -- calibrations ----------------------------------------------------------------------
    def add_calibration(self, cal_id: str, session_id: int, payload: dict[str, Any]) -> None:
        """Store a calibration, make it current and close its session, in one transaction."""
        with self._transaction("store the calibration") as db:
            db.execute(
                "INSERT INTO calibrations (id, created, session_id, payload) VALUES (?, ?, ?, ?)",
                (cal_id, time.time(), session_id, json.dumps(payload)),
            )
            db.execute(
                "INSERT INTO current (slot, calibration_id) VALUES (0, ?) "
                "ON CONFLICT(slot) DO UPDATE SET calibration_id = excluded.calibration_id",
                (cal_id,),
            )
            db.execute(
                "UPDATE sessions SET ended = ?, state = 'published', outcome = ? WHERE id = ?",
                (time.time(), cal_id, session_id),
            )

    def calibration(self, cal_id: str) -> dict[str, Any] | None:
        rows = self._read("SELECT payload FROM calibrations WHERE id = ?", (cal_id,))
        return json.loads(rows[0][0]) if rows else None

    def current(self) -> dict[str, Any] | None:
        rows = self._read(
            "SELECT c.payload FROM current JOIN calibrations c ON c.id = current.calibration_id"
        )
        return json.loads(rows[0][0]) if rows else None

    def history(self, limit: int = 20) -> list[HistoryEntry]:
        """The newest calibrations first, with which one is current."""
        rows = self._read(
            "SELECT c.id, c.created, c.payload, cur.calibration_id IS NOT NULL FROM calibrations c "
            "LEFT JOIN current cur ON cur.calibration_id = c.id ORDER BY c.created DESC LIMIT ?",
            (limit,),
        )
        out = []
        for cal_id, created, payload, current in rows:
            data = json.loads(payload)
            out.append(
                HistoryEntry(
                    str(cal_id),
                    float(created),
                    str(data.get("model", "?")),
                    float(data.get("tre_mm", float("nan"))),
                    len(data.get("pair_ids", [])),
                    bool(current),
                )
            )
        return out

    def set_current(self, cal_id: str, why: str) -> dict[str, Any]:
        """Point "current" at a stored calibration (a rollback), logged in the audit table."""
        payload = self.calibration(cal_id)
        if payload is None:
            raise StoreError(f"no calibration {cal_id!r} in the store (see `history`)")
        before = self.current()
        with self._transaction("change the current calibration") as db:
            db.execute(
                "INSERT INTO current (slot, calibration_id) VALUES (0, ?) "
                "ON CONFLICT(slot) DO UPDATE SET calibration_id = excluded.calibration_id",
                (cal_id,),
            )
            db.execute(
                "INSERT INTO audit (time, action, detail) VALUES (?, 'rollback', ?)",
                (
                    time.time(),
                    json.dumps({"to": cal_id, "from": before and before["id"], "why": why}),
                ),
            )
        return payload

    def audit(self, limit: int = 20) -> list[tuple[float, str, dict[str, Any]]]:
        rows = self._read(
            "SELECT time, action, detail FROM audit ORDER BY id DESC LIMIT ?", (limit,)
        )
        return [(float(t), str(a), json.loads(d)) for t, a, d in rows]

    def rig_id(self, configured: str) -> str:
        """A rig id set from the console (kept here) wins over the config file's."""
        return self.setting("rig_id") or configured

    def setting(self, key: str) -> str | None:
        rows = self._read("SELECT value FROM settings WHERE key = ?", (key,))
        return str(rows[0][0]) if rows else None

    def set_setting(self, key: str, value: str) -> None:
        self._write(
            "INSERT INTO settings (key, value) VALUES (?, ?) "
            "ON CONFLICT(key) DO UPDATE SET value = excluded.value",
            (key, value),
        )
