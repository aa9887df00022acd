"""`uscal certs init` configs on real Zenoh sessions: mTLS, and access control by certificate.

The daemon's session runs the generated router config; robots connect with theirs. A robot
that puts a forged calibration is dropped at the daemon and never reaches another robot's
subscriber (the control run without access control shows the put would have arrived); a
client without a certificate cannot connect at all.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import zenoh
from cryptography import x509

from uscal.daemon.certs import init_certs
from uscal.daemon.sim.stack import free_port


def _open(config: dict[str, Any]) -> Any:
    return zenoh.open(zenoh.Config.from_json5(json.dumps(config)))


def _configs(tmp_path: Path, acl: bool) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    port = free_port()
    issued = init_certs(tmp_path, "rig-01", ["arm-1", "arm-2"], ["localhost", "127.0.0.1"], port)
    daemon = json.loads(issued.daemon_config.read_text())
    daemon["listen"]["endpoints"] = [f"tls/127.0.0.1:{port}"]
    daemon["access_control"]["enabled"] = acl
    arm1 = json.loads(issued.robot_configs["arm-1"].read_text())
    arm2 = json.loads(issued.robot_configs["arm-2"].read_text())
    return daemon, arm1, arm2


def _forged_put_reaches_arm2(tmp_path: Path, acl: bool) -> tuple[list[bytes], list[bytes]]:
    daemon_conf, arm1_conf, arm2_conf = _configs(tmp_path, acl)
    daemon = _open(daemon_conf)
    key = "uscal/rig-01/calibration"
    queryable = daemon.declare_queryable(key, lambda q: q.reply(key, b"signed-by-daemon"))
    arm1, arm2 = _open(arm1_conf), _open(arm2_conf)
    received: list[bytes] = []
    sub = arm2.declare_subscriber(key, lambda s: received.append(s.payload.to_bytes()))
    try:
        time.sleep(1.0)  # the subscription reaches the router
        daemon.put(key, b"from-daemon")
        arm1.put(key, b"forged-by-arm-1")
        time.sleep(1.0)
        answers = [r.ok.payload.to_bytes() for r in arm1.get(key, timeout=2.0) if r.ok]
    finally:
        sub.undeclare()
        queryable.undeclare()
        for s in (arm1, arm2, daemon):
            s.close()
    return received, answers


@pytest.mark.slow
def test_a_robot_cannot_publish_a_calibration(tmp_path: Path) -> None:
    received, answers = _forged_put_reaches_arm2(tmp_path / "acl", acl=True)
    assert received == [b"from-daemon"]
    assert answers == [b"signed-by-daemon"]  # robots may still ask
    # Control: the same network without access control does pass the forgery on.
    received, _ = _forged_put_reaches_arm2(tmp_path / "open", acl=False)
    assert b"forged-by-arm-1" in received


@pytest.mark.slow
def test_a_client_without_a_certificate_cannot_connect(tmp_path: Path) -> None:
    daemon_conf, arm1_conf, _ = _configs(tmp_path, acl=True)
    daemon = _open(daemon_conf)
    try:
        anonymous = dict(arm1_conf)
        tls = dict(anonymous["transport"]["link"]["tls"])
        for k in ("connect_private_key", "connect_certificate", "listen_private_key"):
            tls.pop(k)
        tls.pop("listen_certificate")
        anonymous["transport"] = {"link": {"tls": tls}}
        with pytest.raises(zenoh.ZError, match="Unable to connect"):
            _open(anonymous)
        plain = {"mode": "client", "connect": {"endpoints": anonymous["connect"]["endpoints"]}}
        plain["connect"]["endpoints"] = [
            e.replace("tls/", "tcp/") for e in plain["connect"]["endpoints"]
        ]
        with pytest.raises(zenoh.ZError, match="Unable to connect"):
            _open(plain)
    finally:
        daemon.close()


def test_leaves_are_not_cas_and_carry_names(tmp_path: Path) -> None:
    init_certs(tmp_path, "rig-01", ["arm-1"], ["uscal-rig.local", "10.0.0.5"])
    leaf = x509.load_pem_x509_certificate((tmp_path / "robot-arm-1.pem").read_bytes())
    assert leaf.extensions.get_extension_for_class(x509.BasicConstraints).value.ca is False
    san = leaf.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "uscal-rig.local" in san.get_values_for_type(x509.DNSName)
    ca = x509.load_pem_x509_certificate((tmp_path / "ca.pem").read_bytes())
    leaf.verify_directly_issued_by(ca)
    assert (tmp_path / "ca.key").stat().st_mode & 0o077 == 0


def test_certs_cli_refuses_to_overwrite(tmp_path: Path) -> None:
    cmd = [sys.executable, "-m", "uscal.daemon.cli", "certs", "init", str(tmp_path / "c")]
    first = subprocess.run([*cmd, "--robot", "arm-1"], capture_output=True, text=True, timeout=60)
    assert first.returncode == 0, first.stderr
    assert "config_file" in first.stdout
    again = subprocess.run([*cmd, "--robot", "arm-1"], capture_output=True, text=True, timeout=60)
    assert again.returncode == 2 and "never overwritten" in again.stderr


def test_the_daemon_opens_its_session_from_the_config_file_and_warns_on_plain_tcp(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    from uscal.daemon.config import ZenohConfig
    from uscal.daemon.publish import open_session

    daemon_conf, arm1_conf, _ = _configs(tmp_path, acl=True)
    path = tmp_path / "zenoh-daemon-test.json5"
    path.write_text(json.dumps(daemon_conf))
    session = open_session(ZenohConfig(config_file=str(path)))
    try:
        robot = _open(arm1_conf)  # only works against the TLS listener of that file
        robot.close()
    finally:
        session.close()
    assert "plain" not in caplog.text
    port = free_port()
    plain = open_session(ZenohConfig(listen=[f"tcp/127.0.0.1:{port}"]))
    plain.close()
    assert f"Zenoh on plain tcp/127.0.0.1:{port}" in caplog.text
