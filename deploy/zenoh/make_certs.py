#!/usr/bin/env python3
"""Keys, certificates and passwords for the secured FOAM Zenoh network.

    pip install 'foam[secure]'        # the cryptography package
    python deploy/zenoh/make_certs.py --out /etc/foam/zenoh \
        --router-name foam-uav1.local --router-ip 192.168.8.1

writes, under ``--out``:

- ``certs/ca.pem`` (and ``ca.key``: keep it off the vehicle once the others are made),
- ``certs/router.pem``/``router.key``: the onboard router's TLS identity, valid for the
  names and addresses given (localhost and 127.0.0.1 always),
- ``certs/<host>.pem``/``.key`` for each ``--client-host`` (default ``vehicle`` and
  ``ground``): mutual TLS, so only machines holding a CA-signed key can connect at all,
- ``users.txt``: the router's user/password dictionary (``user:password`` lines), and
  ``passwords/<user>``: one file per user for ``zenoh.password_file``.

With ``--vehicles uav1,uav2,...`` (a fleet on one network) the users are each vehicle's
own (``uav1-camera`` ... ``uav2-mavlink``, plus ``ground``, ``sim``, ``operator`` and
``record``), and ``fleet-router.json5`` is the router's configuration with the fleet's
access control, generated from the service manifests: a vehicle's service may put only on
its own vehicle's keys, the ground station only the perception it serves.

Existing files are kept (``--force`` replaces them), so re-running adds what is missing.
Private keys and password files are written mode 0600. See docs/security.md.
"""

from __future__ import annotations

import argparse
import datetime as dt
import ipaddress
import os
import secrets
import sys
from pathlib import Path

USERS = ("camera", "lidar", "planner", "mavlink", "sim", "record", "ground", "operator")
CLIENT_HOSTS = ("vehicle", "ground")


def _write(path: Path, data: bytes, private: bool, force: bool) -> bool:
    if path.exists() and not force:
        return False
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600 if private else 0o644)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    return True


def make(out: Path, router_names: list[str], router_ips: list[str], client_hosts: list[str],
         users: list[str], days: int = 825, force: bool = False) -> list[Path]:
    try:
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
    except ImportError:
        raise SystemExit("make_certs.py needs the cryptography package: "
                         "pip install 'foam[secure]'") from None

    certs = out / "certs"
    written: list[Path] = []
    now = dt.datetime.now(dt.timezone.utc) - dt.timedelta(minutes=5)

    def pem_key(key: ec.EllipticCurvePrivateKey) -> bytes:
        return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                 serialization.NoEncryption())

    def name(cn: str) -> x509.Name:
        return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "FOAM"),
                          x509.NameAttribute(NameOID.COMMON_NAME, cn)])

    def load_or_make_ca() -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
        key_path, cert_path = certs / "ca.key", certs / "ca.pem"
        if key_path.exists() and cert_path.exists() and not force:
            key = serialization.load_pem_private_key(key_path.read_bytes(), None)
            return key, x509.load_pem_x509_certificate(cert_path.read_bytes())  # type: ignore[return-value]
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (x509.CertificateBuilder().subject_name(name("FOAM CA")).issuer_name(name("FOAM CA"))
                .public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(now).not_valid_after(now + dt.timedelta(days=days))
                .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
                .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True,
                                             crl_sign=True, content_commitment=False,
                                             key_encipherment=False, data_encipherment=False,
                                             key_agreement=False, encipher_only=False,
                                             decipher_only=False), critical=True)
                .sign(key, hashes.SHA256()))
        for p, data, private in ((key_path, pem_key(key), True),
                                 (cert_path, cert.public_bytes(serialization.Encoding.PEM), False)):
            _write(p, data, private, True)
            written.append(p)
        return key, cert

    ca_key, ca_cert = load_or_make_ca()

    def leaf(cn: str, dns: list[str], ips: list[str], server: bool) -> None:
        key_path, cert_path = certs / f"{cn}.key", certs / f"{cn}.pem"
        if key_path.exists() and cert_path.exists() and not force:
            return
        key = ec.generate_private_key(ec.SECP256R1())
        sans: list[x509.GeneralName] = [x509.DNSName(d) for d in dns]
        sans += [x509.IPAddress(ipaddress.ip_address(i)) for i in ips]
        usage = [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH] if server \
            else [ExtendedKeyUsageOID.CLIENT_AUTH]
        b = (x509.CertificateBuilder().subject_name(name(cn)).issuer_name(ca_cert.subject)
             .public_key(key.public_key()).serial_number(x509.random_serial_number())
             .not_valid_before(now).not_valid_after(now + dt.timedelta(days=days))
             .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
             .add_extension(x509.ExtendedKeyUsage(usage), critical=False))
        if sans:
            b = b.add_extension(x509.SubjectAlternativeName(sans), critical=False)
        cert = b.sign(ca_key, hashes.SHA256())
        for p, data, private in ((key_path, pem_key(key), True),
                                 (cert_path, cert.public_bytes(serialization.Encoding.PEM), False)):
            _write(p, data, private, True)
            written.append(p)

    leaf("router", ["localhost", *router_names], ["127.0.0.1", *router_ips], server=True)
    for host in client_hosts:
        leaf(host, [host], [], server=False)

    # the router's dictionary and one password file per user
    dictionary = out / "users.txt"
    known: dict[str, str] = {}
    if dictionary.exists() and not force:
        for line in dictionary.read_text().splitlines():
            if ":" in line:
                u, p = line.split(":", 1)
                known[u] = p
    for user in users:
        if user not in known:
            known[user] = secrets.token_urlsafe(24)
        pw_file = out / "passwords" / user
        if _write(pw_file, known[user].encode(), True, force or not pw_file.exists()):
            written.append(pw_file)
    _write(dictionary, "".join(f"{u}:{p}\n" for u, p in known.items()).encode(), True, True)
    written.append(dictionary)
    return written


def fleet_access(vehicles: str) -> dict:
    """The fleet's access control, from the service manifests (the foam package)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # run from the repository
    try:
        from foam_common.keys import check_vehicle_id
        from foam_common.manifests import fleet_access_control
    except ImportError:
        raise SystemExit("--vehicles needs the foam package (pip install foam)") from None
    vids = [v.strip() for v in vehicles.split(",") if v.strip()]
    try:
        vids = [check_vehicle_id(v) for v in vids]
    except ValueError as exc:
        raise SystemExit(f"--vehicles: {exc}") from None
    if not vids or len(set(vids)) != len(vids):
        raise SystemExit(f"--vehicles {vehicles!r}: distinct vehicle ids, comma-separated")
    return fleet_access_control(vids)


def write_fleet_router(out: Path, access_control: dict) -> Path:
    """The fleet's router configuration (JSON, which JSON5 reads), pointing at ``out``."""
    import json

    out = out.resolve()
    conf = {"mode": "router", "listen": {"endpoints": ["tls/0.0.0.0:7447"]},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
            "transport": {"link": {"tls": {
                "root_ca_certificate": str(out / "certs/ca.pem"),
                "listen_certificate": str(out / "certs/router.pem"),
                "listen_private_key": str(out / "certs/router.key"), "enable_mtls": True}},
                "auth": {"usrpwd": {"dictionary_file": str(out / "users.txt")}}},
            "access_control": access_control}
    path = out / "fleet-router.json5"
    _write(path, json.dumps(conf, indent=1).encode(), False, True)
    return path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, type=Path, help="e.g. /etc/foam/zenoh")
    p.add_argument("--router-name", action="append", default=[],
                   help="a DNS name the router is reached by (repeatable)")
    p.add_argument("--router-ip", action="append", default=[],
                   help="an address the router is reached at (repeatable)")
    p.add_argument("--client-host", action="append", default=None,
                   help=f"a client machine (repeatable; default {', '.join(CLIENT_HOSTS)})")
    p.add_argument("--user", action="append", default=None,
                   help=f"a Zenoh user (repeatable; default {', '.join(USERS)})")
    p.add_argument("--vehicles", help="a fleet: comma-separated vehicle ids (uav1,uav2): "
                   "per-vehicle users and fleet-router.json5")
    p.add_argument("--days", type=int, default=825, help="certificate validity")
    p.add_argument("--force", action="store_true", help="replace existing files")
    args = p.parse_args(argv)
    try:
        for ip in args.router_ip:
            ipaddress.ip_address(ip)
    except ValueError as e:
        raise SystemExit(f"--router-ip: {e}") from None
    users = args.user or list(USERS)
    fleet = None
    if args.vehicles:
        fleet = fleet_access(args.vehicles)
        users = args.user or [u for s in fleet["subjects"] if s["id"] == "everyone"
                              for u in s["usernames"]]
    written = make(args.out, args.router_name, args.router_ip,
                   args.client_host or list(CLIENT_HOSTS), users, args.days, args.force)
    if fleet is not None:
        written.append(write_fleet_router(args.out, fleet))
    for path in written:
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
