"""The field-service console: line editing, the PIN, and the daemon driven through a pty."""

from __future__ import annotations

import asyncio
import json
import re
import time
from pathlib import Path

import pytest
import serial
from hypothesis import given, settings
from hypothesis import strategies as st

from uscal.daemon.config import SIM_PIN
from uscal.daemon.console_line import MAX_LINE, Cancelled, Line, LineEditor, LineError
from uscal.daemon.pin import PinFormatError, PinGate, hash_pin, parse_hash, verify_pin
from uscal.daemon.sim.stack import running_sim

# -- line editing -------------------------------------------------------------------------------


def test_backspace_ctrl_u_ctrl_c_and_crlf() -> None:
    ed = LineEditor()
    echo, events = ed.feed(b"stau\x7ftus\r\n")
    assert events == [Line("status")]
    assert echo == b"stau\b \btus\r\n"
    assert ed.feed(b"junk\x15help\n")[1] == [Line("help")]
    assert ed.feed(b"abo\x03")[1] == [Cancelled()]
    assert ed.feed(b"\x1b[A\x1b[Dhistory\r")[1] == [Line("history")]  # arrows skipped


def test_overlong_and_binary_lines_are_errors_not_commands() -> None:
    ed = LineEditor()
    (event,) = ed.feed(b"a" * (MAX_LINE + 50) + b"\r")[1]
    assert isinstance(event, LineError) and "longer than" in event.message
    (event,) = ed.feed(b"sta\xff\xfetus\r")[1]
    assert isinstance(event, LineError) and "2 non-text bytes" in event.message
    assert ed.feed(b"status\r")[1] == [Line("status")]  # the next line is fine again


def test_no_echo_while_the_pin_is_typed() -> None:
    ed = LineEditor()
    ed.echo = False
    echo, events = ed.feed(b"1234\r")
    assert events == [Line("1234")] and b"1" not in echo


@settings(max_examples=300)
@given(st.binary(max_size=600))
def test_any_bytes_give_only_clean_lines_or_errors(data: bytes) -> None:
    ed = LineEditor()
    _, events = ed.feed(data)
    for ev in events:
        assert isinstance(ev, Line | LineError | Cancelled)
        if isinstance(ev, Line):
            assert len(ev.text) <= MAX_LINE
            assert all(0x20 <= ord(c) <= 0x7E for c in ev.text)


# -- the PIN ------------------------------------------------------------------------------------


def test_pin_hash_round_trip_and_format_errors() -> None:
    stored = hash_pin("4711")
    assert stored.startswith("scrypt$16384$8$1$") and "4711" not in stored
    assert verify_pin("4711", stored) and not verify_pin("4712", stored)
    assert hash_pin("4711") != stored  # salted
    with pytest.raises(PinFormatError):
        parse_hash("4711")
    with pytest.raises(PinFormatError, match="out of range"):
        parse_hash("scrypt$1000$8$1$00$" + "00" * 32)


def test_five_wrong_pins_lock_with_a_growing_delay() -> None:
    now = [0.0]
    gate = PinGate(hash_pin("4711"), max_attempts=5, lockout_s=60.0, clock=lambda: now[0])
    for _ in range(5):
        assert not gate.check("0000")
    assert gate.locked_for() == pytest.approx(60.0)
    assert not gate.check("4711")  # even the right PIN is refused while locked
    now[0] = 61.0
    for _ in range(5):
        gate.check("0000")
    assert gate.locked_for() == pytest.approx(120.0)  # doubled
    now[0] = 200.0
    assert gate.check("4711") and gate.lockouts == 0


# -- through the pty, as picocom would ----------------------------------------------------------


class Terminal:
    """The person at picocom: types lines, reads what comes back."""

    def __init__(self, path: Path) -> None:
        self.port = serial.Serial(str(path), 115200, timeout=0)
        self.seen = b""

    def type(self, text: str | bytes) -> None:
        self.port.write(text.encode() if isinstance(text, str) else text)

    async def expect(self, pattern: str, timeout: float = 20.0) -> str:
        deadline = time.monotonic() + timeout
        regex = re.compile(pattern.encode())
        while time.monotonic() < deadline:
            self.seen += self.port.read(65536)
            match = regex.search(self.seen)
            if match:
                self.seen = self.seen[match.end() :]
                return match.group(0).decode(errors="replace")
            await asyncio.sleep(0.02)
        raise AssertionError(f"no {pattern!r} in {self.seen[-600:]!r}")

    def close(self) -> None:
        self.port.close()


def _subscribe(endpoint: str, rig_id: str):  # type: ignore[no-untyped-def]
    import zenoh

    conf = {
        "mode": "peer",
        "connect": {"endpoints": [endpoint]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }
    session = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
    received: list[dict[str, object]] = []
    sub = session.declare_subscriber(
        f"uscal/{rig_id}/calibration", lambda s: received.append(json.loads(s.payload.to_bytes()))
    )
    return session, sub, received


@pytest.mark.slow
def test_a_whole_calibration_through_the_console_only(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with running_sim(tmp_path, points=6) as r:
            session, sub, received = _subscribe(r.config.zenoh.listen[0], r.config.rig.id)
            await asyncio.sleep(0.5)  # the subscriber's declaration reaches the daemon
            term = Terminal(r.rig.console.path)
            try:
                term.type("\r")
                await term.expect(r"uscal\[idle\]> ")
                term.type("start\r")
                await term.expect("PIN: ")
                term.type(SIM_PIN + "\r")
                await term.expect(r"\* session: session \d+ started")
                stored, published = 0, False
                for i in range(30):
                    r.rig.world.needle = i  # the operator sets the next needle position
                    term.type("capture\r")
                    while True:  # the outcome of this capture, and of a solve it started
                        line = await term.expect(r"\* (captured|rejected|published): [^\r]*")
                        stored += line.startswith("* captured")
                        published = line.startswith("* published: calibration cal-")
                        if published or "pair" not in line or r.daemon.state.value != "solving":
                            break
                    if published:
                        break
                assert published
            finally:
                term.close()
            for _ in range(100):
                if received:
                    break
                await asyncio.sleep(0.05)
            assert received and received[-1]["id"] == r.daemon.last_calibration["id"]  # type: ignore[index]
            assert stored >= 6
            sub.undeclare()
            session.close()

    asyncio.run(scenario())


def test_junk_gets_error_lines_and_the_daemon_keeps_serving(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with running_sim(tmp_path, points=6) as r:
            term = Terminal(r.rig.console.path)
            try:
                term.type(bytes(range(256)) + b"\r")
                await term.expect("error: .*non-text bytes")
                term.type("x" * 5000 + "\r")
                await term.expect("error: line longer than 200 characters")
                term.type("rm -rf /\r")
                await term.expect("error: unknown command 'rm'")
                term.type('calibration "unclosed\r')
                await term.expect("error: No closing quotation")
                term.type("half a line\x03")
                await term.expect(r"\^C")
                term.type("status\r")
                await term.expect(r"state      idle")
                term.type("help\r")
                await term.expect("rollback")
                term.type("hw\r")
                await term.expect("mcu .*connected True")
            finally:
                term.close()
            assert r.daemon.state.value == "idle"
            assert r.console.errors >= 2

    asyncio.run(scenario())


def test_wrong_pins_lock_the_console_and_the_pin_is_never_echoed(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with running_sim(tmp_path, points=6) as r:
            term = Terminal(r.rig.console.path)
            try:
                for _ in range(5):
                    term.type("start\r")
                    await term.expect("PIN: ")
                    term.type("9876\r")
                    reply = await term.expect(r"error: wrong PIN[^\r]*")
                    assert "9876" not in reply
                assert "locked for 60 s" in reply
                term.type("start\r")
                await term.expect("error: locked after wrong PINs: try again in")
                term.type("log 50\r")
                text = await term.expect(r"locked for 60 s after wrong PINs")
                assert "9876" not in text and SIM_PIN not in text
                term.type("status\r")
                text += await term.expect(r"signing +key [^\r]*")
            finally:
                term.close()
            assert r.daemon.session is None
            # No secret in what the console, the status topic or the log shows.
            key_pem = r.config.store.signing_key_path.read_text()
            secret_key = "".join(key_pem.splitlines()[1:-1])
            salt, digest = r.config.console.pin_hash.split("$")[-2:]
            shown = text + json.dumps(r.daemon.get_status())
            for secret in (SIM_PIN, "9876", salt, digest, secret_key):
                assert secret not in shown

    asyncio.run(scenario())


def test_hash_pin_cli_prints_a_config_line_that_loads() -> None:
    import subprocess
    import sys

    from uscal.daemon.config import ConfigError, parse_config

    out = subprocess.run(
        [sys.executable, "-m", "uscal.daemon.cli", "console", "hash-pin", "--stdin"],
        input="2468\n",
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    value = out.stdout.split('"')[1]
    assert verify_pin("2468", value) and "2468" not in out.stdout
    assert parse_config({"console": {"pin_hash": value}}).console.pin_hash == value
    with pytest.raises(ConfigError, match=r"\[console\] pin_hash: expected scrypt"):
        parse_config({"console": {"pin_hash": "2468"}})


@pytest.mark.slow
def test_rollback_and_verify_from_the_console(tmp_path: Path) -> None:
    from uscal.daemon.sim.rig import operate

    async def scenario() -> None:
        async with running_sim(tmp_path, points=6) as r:
            assert await operate(r.rig, 6)
            first = r.daemon.last_calibration["id"]  # type: ignore[index]
            r.rig.world.needle = 0
            assert await operate(r.rig, 6)
            second = r.daemon.last_calibration["id"]  # type: ignore[index]
            assert first != second
            term = Terminal(r.rig.console.path)
            try:
                term.type("history\r")
                await term.expect(rf"\* {second} .*\r\n  {first} ")
                term.type(f"rollback {first}\r")
                await term.expect("PIN: ")
                term.type(SIM_PIN + "\r")
                await term.expect(
                    rf"\* rollback: current calibration is now {first} \(was {second}\)"
                )
                term.type("verify\r")  # unlocked: no PIN again
                line = await term.expect(r"\* verified: verify against \S+: [0-9.]+ mm[^\r]*")
                assert first in line and "within" in line
                term.type("rollback cal-nonexistent\r")
                await term.expect("error: no calibration 'cal-nonexistent'")
            finally:
                term.close()
            session, _, _ = _subscribe(r.config.zenoh.listen[0], r.config.rig.id)
            try:
                replies = list(session.get(f"uscal/{r.config.rig.id}/calibration"))
                payloads = [json.loads(x.ok.payload.to_bytes()) for x in replies if x.ok]
            finally:
                session.close()
            assert [p["id"] for p in payloads] == [first]
            audit = r.store.audit()
            assert audit[0][1] == "rollback" and audit[0][2]["to"] == first

    asyncio.run(scenario())


def test_console_fuzz_finds_no_crash() -> None:
    from uscal.daemon.bench_soak import console_fuzz

    result = console_fuzz(3000, seed=5)
    assert result["crashes"] == 0, result["first_crash"]
    assert result["lines"] > 500 and result["errors"] > 500  # both paths were exercised
