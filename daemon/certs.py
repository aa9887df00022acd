"""`uscal certs init`: a small CA, certificates for the daemon and each robot, and the Zenoh
configs that use them (TLS with mutual authentication, deny-by-default access control).

The daemon runs as the rig network's Zenoh router; robots connect to it as clients with
their own certificate. Access control is bound to certificate common names: robots
(`robot-<name>`) may subscribe, query and watch liveliness on `uscal/<rig>/**` and receive
what the daemon sends; nothing else, so a robot cannot put or answer a calibration. The
daemon's own operations are local and not restricted. Leaves carry `CA:FALSE` and a
subjectAltName (zenoh refuses a CA certificate used as an end entity).
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

CA_DAYS = 3650
LEAF_DAYS = 825


@dataclass(frozen=True)
class Issued:
    directory: Path
    daemon_config: Path
    robot_configs: dict[str, Path]


def _name(common_name: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def _write_key(key: ec.EllipticCurvePrivateKey, path: Path) -> None:
    pem = key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(pem)


def _write_cert(cert: x509.Certificate, path: Path) -> None:
    path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))


def _leaf(
    ca: x509.Certificate,
    ca_key: ec.EllipticCurvePrivateKey,
    common_name: str,
    hosts: list[str],
    now: datetime.datetime,
) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    key = ec.generate_private_key(ec.SECP256R1())
    names: list[x509.GeneralName] = []
    for host in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            names.append(x509.DNSName(host))
    cert = (
        x509.CertificateBuilder()
        .subject_name(_name(common_name))
        .issuer_name(ca.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now)
        .not_valid_after(now + datetime.timedelta(days=LEAF_DAYS))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(x509.SubjectAlternativeName(names), critical=False)
        .add_extension(
            x509.ExtendedKeyUsage(
                [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
            ),
            critical=False,
        )
        .sign(ca_key, hashes.SHA256())
    )
    return key, cert


def _tls(directory: Path, stem: str) -> dict[str, object]:
    key, cert = str(directory / f"{stem}.key"), str(directory / f"{stem}.pem")
    return {
        "root_ca_certificate": str(directory / "ca.pem"),
        "enable_mtls": True,
        "listen_private_key": key,
        "listen_certificate": cert,
        "connect_private_key": key,
        "connect_certificate": cert,
    }


def daemon_zenoh_config(
    directory: Path, rig_id: str, robots: list[str], listen: str
) -> dict[str, object]:
    keys = [f"uscal/{rig_id}/**"]
    return {
        "mode": "router",
        "listen": {"endpoints": [listen]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tls": _tls(directory, "daemon")}},
        "access_control": {
            "enabled": True,
            "default_permission": "deny",
            "rules": [
                {
                    "id": "robots_ask",
                    "messages": [
                        "declare_subscriber",
                        "query",
                        "declare_liveliness_subscriber",
                        "liveliness_query",
                    ],
                    "flows": ["ingress"],
                    "permission": "allow",
                    "key_exprs": keys,
                },
                {
                    "id": "robots_receive",
                    "messages": ["put", "delete", "reply", "liveliness_token"],
                    "flows": ["egress"],
                    "permission": "allow",
                    "key_exprs": keys,
                },
            ],
            "subjects": [
                {"id": "robots", "cert_common_names": [f"robot-{name}" for name in robots]}
            ],
            "policies": [{"rules": ["robots_ask", "robots_receive"], "subjects": ["robots"]}],
        },
    }


def robot_zenoh_config(directory: Path, name: str, connect: str) -> dict[str, object]:
    return {
        "mode": "client",
        "connect": {"endpoints": [connect]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tls": _tls(directory, f"robot-{name}")}},
    }


def init_certs(
    directory: Path,
    rig_id: str,
    robots: list[str],
    hosts: list[str],
    port: int = 7447,
) -> Issued:
    """Write the CA, the daemon's and each robot's certificate and key, and Zenoh configs."""
    directory.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now(datetime.UTC)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca = (
        x509.CertificateBuilder()
        .subject_name(_name(f"uscal {rig_id} CA"))
        .issuer_name(_name(f"uscal {rig_id} CA"))
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now)
        .not_valid_after(now + datetime.timedelta(days=CA_DAYS))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                key_cert_sign=True,
                crl_sign=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .sign(ca_key, hashes.SHA256())
    )
    _write_key(ca_key, directory / "ca.key")
    _write_cert(ca, directory / "ca.pem")
    key, cert = _leaf(ca, ca_key, f"uscal-{rig_id}", hosts, now)
    _write_key(key, directory / "daemon.key")
    _write_cert(cert, directory / "daemon.pem")
    host = hosts[0]
    listen = f"tls/{'[::]' if ':' in host else '0.0.0.0'}:{port}"
    daemon_config = directory / "zenoh-daemon.json5"
    daemon_config.write_text(
        json.dumps(daemon_zenoh_config(directory, rig_id, robots, listen), indent=2) + "\n"
    )
    robot_configs = {}
    for name in robots:
        key, cert = _leaf(ca, ca_key, f"robot-{name}", hosts, now)
        _write_key(key, directory / f"robot-{name}.key")
        _write_cert(cert, directory / f"robot-{name}.pem")
        path = directory / f"zenoh-robot-{name}.json5"
        path.write_text(
            json.dumps(robot_zenoh_config(directory, name, f"tls/{host}:{port}"), indent=2) + "\n"
        )
        robot_configs[name] = path
    return Issued(directory, daemon_config, robot_configs)
