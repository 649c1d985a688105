"""The service manifests against every file that names a service's keys or its name."""

from __future__ import annotations

import importlib
import re
import sys

import pytest
import yaml

from foam_common import messages as m
from foam_common.keys import Keys
from foam_common.manifests import MANIFESTS, key_matches, markdown
from foam_common.service import Service
from tests.conftest import REPO

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

KEYS = Keys("uav1")


def acl() -> dict:
    """deploy/zenoh/secure/router.json5's access control (JSON5's flow style is YAML once
    its // comments are gone)."""
    text = re.sub(r"(^|\s)//[^\n]*", r"\1", (REPO / "deploy/zenoh/secure/router.json5")
                  .read_text())
    return yaml.safe_load(text)["access_control"]


def put_grants(user: str) -> list[str]:
    """The key expressions the ACL lets ``user`` put on."""
    a = acl()
    subjects = {s["id"] for s in a["subjects"] if user in s["usernames"]}
    rules = {r for p in a["policies"] if subjects & set(p["subjects"]) for r in p["rules"]}
    return [k for r in a["rules"] if r["id"] in rules and "put" in r["messages"]
            and "ingress" in r["flows"] for k in r["key_exprs"]]


def test_key_expressions_match_as_zenoh_does():
    assert key_matches("foam/*/state", "foam/uav1/state")
    assert not key_matches("foam/*/state", "foam/uav1/sensor/state")
    assert key_matches("foam/**", "foam/sim/episode/world")
    assert key_matches("foam/*/sensor/**", "foam/uav1/sensor/camera/image")
    assert not key_matches("foam/*/sensor/**", "foam/uav1/state")


@pytest.mark.parametrize("name", sorted(MANIFESTS))
def test_a_manifest_names_real_keys_messages_settings_and_code(name):
    mf = MANIFESTS[name]
    from foam_common.config import SECTIONS

    assert set(mf.sections) <= set(SECTIONS)
    for t in (*mf.subscribes, *mf.publishes):
        assert t.expr(KEYS).startswith("foam/")
        assert t.message == "any" or t.message in m.MESSAGE_TYPES, t
    module = importlib.import_module(mf.module)
    services = [v for v in vars(module).values() if isinstance(v, type) and
                issubclass(v, Service) and v is not Service]
    assert [s.name for s in services] == [name]
    assert services[0].sections == mf.sections  # the shell reads what the manifest says
    scripts = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts[mf.console_script] == f"{mf.module}:main"


@pytest.mark.parametrize("name", sorted(MANIFESTS))
def test_the_acl_grants_each_service_exactly_the_puts_of_its_manifest(name):
    mf = MANIFESTS[name]
    users = {u for s in acl()["subjects"] for u in s["usernames"]}
    if not mf.onboard and name not in users:
        pytest.skip(f"{name} runs off the vehicle, outside the secured network")
    assert name in users, f"{name} runs onboard: the secured router must know it"
    everyone = next(s for s in acl()["subjects"] if s["id"] == "everyone")["usernames"]
    assert name in everyone  # to subscribe, answer status and hold its token
    grants = put_grants(name)
    published = mf.key_exprs(KEYS, "publishes")
    for key in published:
        assert any(key_matches(g, key) for g in grants), f"{name} may not put {key}"
    for g in grants:  # least privilege: nothing granted that it never puts
        assert any(key_matches(g, key) for key in published), f"{name} needs no put on {g}"


def test_the_certificate_script_makes_a_user_for_every_service_in_the_acl():
    text = (REPO / "deploy/zenoh/make_certs.py").read_text()
    users = set(re.search(r"^USERS = \(([^)]*)\)", text, re.M).group(1).replace('"', "")
                .replace(" ", "").split(","))
    acl_users = {u for s in acl()["subjects"] for u in s["usernames"]}
    assert users == acl_users


def test_compose_runs_every_service_by_its_manifest():
    compose = yaml.safe_load((REPO / "docker-compose.yml").read_text())["services"]
    named = {}
    for svc in compose.values():
        name = svc.get("environment", {}).get("FOAM_SERVICE")
        if name is None:
            continue  # the router
        assert name in MANIFESTS, name
        assert svc["command"][0] == MANIFESTS[name].console_script
        named.setdefault(name, []).append(svc)
    assert set(named) == set(MANIFESTS)
    for name, svcs in named.items():  # the vehicle image carries what runs onboard only
        for svc in svcs:
            if svc.get("image") == "foam:latest":
                assert MANIFESTS[name].onboard, name


def test_the_systemd_target_starts_onboard_services_only():
    text = (REPO / "deploy/jetson/foam.target").read_text()
    wanted = re.findall(r"foam@(\w+)\.service", text)
    assert wanted and all(MANIFESTS[w].onboard for w in wanted)


def test_docs_services_md_is_generated_from_the_manifests():
    assert (REPO / "docs/services.md").read_text() == markdown(), \
        "run: python -m foam_common.manifests > docs/services.md"


def test_a_fleets_acl_keeps_each_vehicle_to_its_own_keys():
    from foam_common.manifests import fleet_access_control

    a = fleet_access_control(["uav1", "uav2", "uav10"])
    grants = {r["id"].removeprefix("put-"): r["key_exprs"] for r in a["rules"]
              if r["id"].startswith("put-")}
    for vid in ("uav1", "uav2", "uav10"):
        for name in ("camera", "lidar", "planner", "mavlink"):
            keys = grants[f"{vid}-{name}"]
            assert keys and all(k.startswith(f"foam/{vid}/") for k in keys)
    assert "foam/uav2/planner/command" in grants["uav2-planner"]
    assert not any("command" in k or k.endswith("/state") for k in grants["ground"])
    assert {k.split("/")[1] for k in grants["ground"]} == {"uav1", "uav2", "uav10"}
    assert all(k.split("/")[3] == "occupancy" or "perception" in k for k in grants["ground"])
    everyone = next(s for s in a["subjects"] if s["id"] == "everyone")["usernames"]
    assert "uav10-planner" in everyone and "record" in everyone
