"""Zenoh publication: the current calibration (put + queryable), status, events, liveliness.

Callbacks never block: the queryable answers from an in-memory copy of the current
calibration, or from the store for `calibration/<id>`.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from typing import Any

from uscal.daemon.config import ZenohConfig

log = logging.getLogger("uscal.zenoh")


def zenoh_config(cfg: ZenohConfig) -> dict[str, Any]:
    """The Zenoh session config as JSON, from the daemon's [zenoh] section."""
    conf: dict[str, Any] = {
        "mode": cfg.mode,
        "scouting": {
            "multicast": {"enabled": cfg.multicast_scouting},
            "gossip": {"enabled": cfg.multicast_scouting},
        },
    }
    if cfg.listen:
        conf["listen"] = {"endpoints": list(cfg.listen)}
    if cfg.connect:
        # Retry at most every second, so the daemon is back within ~1 s of a router restart
        # (zenoh's default back-off took 2.5 s after an 8 s outage here).
        retry = {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}
        conf["connect"] = {"endpoints": list(cfg.connect), "retry": retry}
    return conf


def open_session(cfg: ZenohConfig) -> Any:
    """A Zenoh session from the config file when one is given, else from the [zenoh] keys."""
    import zenoh

    if cfg.config_file:
        return zenoh.open(zenoh.Config.from_file(cfg.config_file))
    plain = [e for e in [*cfg.listen, *cfg.connect] if e.split("/", 1)[0] in ("tcp", "udp")]
    if plain:
        log.warning(
            "Zenoh on plain %s: anyone on that network can read and publish; for TLS with "
            "certificates and access control run `uscal certs init` and set [zenoh] config_file",
            ", ".join(plain),
        )
    return zenoh.open(zenoh.Config.from_json5(json.dumps(zenoh_config(cfg))))


class Publisher:
    def __init__(
        self, cfg: ZenohConfig, rig_id: str, lookup: Callable[[str], dict[str, Any] | None]
    ) -> None:
        self.cfg = cfg
        self.prefix = f"uscal/{rig_id}"
        self.lookup = lookup
        self._current: bytes | None = None
        self._session: Any = None
        self._keep: list[Any] = []
        self.queries_answered = 0
        self.puts = 0

    def open(self) -> None:
        self._session = open_session(self.cfg)
        s = self._session
        self._keep = [
            s.declare_queryable(f"{self.prefix}/calibration", self._on_current),
            s.declare_queryable(f"{self.prefix}/calibration/*", self._on_by_id),
            s.liveliness().declare_token(f"{self.prefix}/alive"),
        ]
        log.info("zenoh session open (%s), keys under %s/", self.cfg.mode, self.prefix)

    def close(self) -> None:
        for entity in self._keep:
            try:
                entity.undeclare()
            except Exception as exc:  # zenoh raises its own error types on a closed session
                log.debug("undeclare: %s", exc)
        self._keep = []
        if self._session is not None:
            self._session.close()
            self._session = None

    @property
    def is_open(self) -> bool:
        return self._session is not None

    def set_current(self, payload: dict[str, Any] | None, announce: bool = True) -> None:
        self._current = None if payload is None else json.dumps(payload).encode()
        if announce and self._current is not None:
            self._put(f"{self.prefix}/calibration", self._current)

    def status(self, status: dict[str, Any]) -> None:
        self._put(f"{self.prefix}/status", json.dumps(status).encode())

    def event(self, event: dict[str, Any]) -> None:
        self._put(f"{self.prefix}/events", json.dumps(event).encode())

    def _put(self, key: str, payload: bytes) -> None:
        if self._session is None:
            return
        self._session.put(key, payload)
        self.puts += 1

    def _on_current(self, query: Any) -> None:
        if self._current is not None:
            query.reply(f"{self.prefix}/calibration", self._current)
            self.queries_answered += 1

    def _on_by_id(self, query: Any) -> None:
        cal_id = str(query.key_expr).rsplit("/", 1)[-1]
        if "*" in cal_id:
            return
        payload = self.lookup(cal_id)
        if payload is not None:
            query.reply(f"{self.prefix}/calibration/{cal_id}", json.dumps(payload).encode())
            self.queries_answered += 1

    def get_status(self) -> dict[str, Any]:
        return {"open": self.is_open, "puts": self.puts, "queries_answered": self.queries_answered}
