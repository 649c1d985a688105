"""Every service, running as its own process, declares the keys its manifest says."""

from __future__ import annotations

from dataclasses import replace

import pytest

from foam_common.bus import Bus, query_status
from foam_common.config import load_config
from foam_common.manifests import MANIFESTS
from tests.conftest import free_port
from tests.integration.procs import Procs, wait_for

pytestmark = pytest.mark.integration


def test_running_services_declare_what_their_manifests_say(router_endpoint, tmp_path):
    extra = {"mavlink": ("--connection", f"udpin:127.0.0.1:{free_port()}"),
             "record": ("--out", str(tmp_path / "r.mcap")), "sim": ("--world", "pole")}
    bus = Bus.open(load_config(overrides=[f"zenoh.connect={router_endpoint}"], env={}), "test")
    try:
        with Procs(router_endpoint, tmp_path) as procs:
            for name in MANIFESTS:
                procs.start(name, *extra.get(name, ()))
            status: dict[str, dict] = {}

            def all_up() -> bool:
                status.update({s["service"]: s for s in query_status(bus.session, bus.keys,
                                                                      1.0)})
                return set(status) >= set(MANIFESTS)

            assert wait_for(all_up, 60), (set(MANIFESTS) - set(status),
                                          {n: procs.log(n)[-500:] for n in MANIFESTS})
            for name, mf in MANIFESTS.items():
                assert status[name]["publishes"] or status[name]["subscribes"]
                assert mf.differences(bus.keys, status[name]) == [], name
            # and the difference is seen: a manifest without one of the sim's keys
            sim = MANIFESTS["sim"]
            short = replace(sim, publishes=sim.publishes[1:])
            assert short.differences(bus.keys, status["sim"]) == [
                f"publishes {bus.keys.image} (not in its manifest)"]
    finally:
        bus.close()
