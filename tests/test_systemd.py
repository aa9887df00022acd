"""systemd integration: READY=1, STATUS=, watchdog pings from the loop; the unit verifies."""

from __future__ import annotations

import asyncio
import os
import shutil
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from uscal.daemon.sim.stack import running_sim

pytest.importorskip("systemd.daemon", reason="systemd-python is a dev dependency")

DEPLOY = Path(__file__).parent.parent / "deploy"


class NotifySocket:
    """The service manager's end: an AF_UNIX datagram socket that records what arrives."""

    def __init__(self, path: Path) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.1)
        self.messages: list[tuple[float, str]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._collect, daemon=True)
        self._thread.start()

    def _collect(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            for line in data.decode().splitlines():
                self.messages.append((time.monotonic(), line))

    def times(self, prefix: str) -> list[float]:
        return [t for t, line in self.messages if line.startswith(prefix)]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1)
        self.sock.close()


def test_ready_status_and_watchdog_pings_stop_when_the_loop_blocks(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    manager = NotifySocket(tmp_path / "notify.sock")
    monkeypatch.setenv("NOTIFY_SOCKET", str(tmp_path / "notify.sock"))
    monkeypatch.setenv("WATCHDOG_USEC", "400000")  # pings every 0.2 s

    async def scenario() -> tuple[float, float]:
        async with running_sim(tmp_path, points=6):
            await asyncio.sleep(1.2)
            blocked = time.monotonic()
            time.sleep(1.5)  # a hung loop: a blocking call where none belongs
            unblocked = time.monotonic()
            await asyncio.sleep(0.8)
            return blocked, unblocked

    try:
        blocked, unblocked = asyncio.run(scenario())
    finally:
        manager.close()
    assert manager.times("READY=1"), manager.messages
    statuses = [line for _, line in manager.messages if line.startswith("STATUS=")]
    assert any(s.startswith("STATUS=idle") for s in statuses), statuses
    pings = manager.times("WATCHDOG=1")
    before = [t for t in pings if t < blocked]
    during = [t for t in pings if blocked + 0.05 < t < unblocked - 0.05]
    after = [t for t in pings if t > unblocked]
    assert len(before) >= 4, pings
    assert during == [], "pings went on while the loop was blocked"
    assert len(after) >= 2, pings
    assert manager.times("STOPPING=1")


def test_without_notify_socket_nothing_is_sent(monkeypatch: pytest.MonkeyPatch) -> None:
    from uscal.daemon.notify import Notifier

    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    notifier = Notifier()
    notifier.ready("idle")
    assert not notifier.enabled and notifier.sent == 0


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="needs systemd-analyze")
def test_the_unit_passes_systemd_analyze_verify(tmp_path: Path) -> None:
    # verify wants ExecStart's binary to exist: point it at this checkout's uscal.
    uscal = Path(sys.executable).parent / "uscal"
    unit = (DEPLOY / "uscal.service").read_text()
    assert "ExecStart=/opt/uscal/venv/bin/uscal run --config /etc/uscal/uscal.toml" in unit
    local = tmp_path / "uscal.service"
    local.write_text(unit.replace("/opt/uscal/venv/bin/uscal", str(uscal)))
    out = subprocess.run(
        ["systemd-analyze", "verify", "--man=no", str(local)],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "SYSTEMD_LOG_LEVEL": "notice"},
    )
    # verify exits 0 even for unknown keys; it names the file in every complaint.
    complaints = [line for line in (out.stdout + out.stderr).splitlines() if str(local) in line]
    assert out.returncode == 0, out.stdout + out.stderr
    assert complaints == [], complaints
