"""deploy/zenoh/make_certs.py: what it writes, with what permissions, and that a re-run keeps it."""

from __future__ import annotations

import importlib.util
import stat
from pathlib import Path

import pytest

from tests.conftest import REPO

pytest.importorskip("cryptography")


def load_script():
    spec = importlib.util.spec_from_file_location("make_certs",
                                                  REPO / "deploy" / "zenoh" / "make_certs.py")
    module = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    return module


def test_keys_are_private_certificates_verify_and_a_rerun_keeps_them(tmp_path: Path):
    from cryptography import x509

    mc = load_script()
    mc.make(tmp_path, ["foam-uav1.local"], ["192.168.8.1"], ["vehicle", "ground"],
            ["planner", "mavlink"])
    certs = tmp_path / "certs"
    for key in ("ca.key", "router.key", "vehicle.key", "ground.key"):
        assert stat.S_IMODE((certs / key).stat().st_mode) == 0o600
    assert stat.S_IMODE((tmp_path / "users.txt").stat().st_mode) == 0o600
    ca = x509.load_pem_x509_certificate((certs / "ca.pem").read_bytes())
    router = x509.load_pem_x509_certificate((certs / "router.pem").read_bytes())
    router.verify_directly_issued_by(ca)
    sans = router.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert {"localhost", "foam-uav1.local"} <= set(sans.get_values_for_type(x509.DNSName))
    users = dict(line.split(":", 1) for line in (tmp_path / "users.txt").read_text().split())
    assert set(users) == {"planner", "mavlink"}
    assert (tmp_path / "passwords" / "planner").read_text() == users["planner"]
    # a re-run adds a user and keeps everything that exists
    before = (certs / "router.pem").read_bytes(), users["planner"]
    mc.make(tmp_path, [], [], ["vehicle"], ["planner", "mavlink", "sim"])
    users2 = dict(line.split(":", 1) for line in (tmp_path / "users.txt").read_text().split())
    assert ((certs / "router.pem").read_bytes(), users2["planner"]) == before
    assert "sim" in users2
