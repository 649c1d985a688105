"""The planner service decides on each new occupancy too (planner.decide_on = any), or only
on each vehicle state (state: lockstep's rule)."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from foam_common import messages as m
from foam_common.bus import Bus, live_services
from foam_common.config import load_config
from tests.integration.procs import Procs, wait_for

pytestmark = pytest.mark.integration


@pytest.mark.parametrize("decide_on", ["any", "state"])
def test_an_occupancy_alone_brings_a_decision_only_with_any(tmp_path, router_endpoint,
                                                            decide_on):
    cfg = load_config(None, [f"zenoh.connect={router_endpoint}"])
    with Procs(router_endpoint, tmp_path, [f"planner.decide_on={decide_on}"]) as procs, \
            Bus.open(cfg, "t") as bus:
        procs.start("planner")
        assert wait_for(lambda: "planner" in live_services(bus.session, bus.keys, 0.5), 20)
        decisions: list[m.PlannerDecision] = []
        bus.subscribe(bus.keys.decision, m.PlannerDecision, lambda d, t: decisions.append(d))
        goal, state = bus.publisher(bus.keys.goal), bus.publisher(bus.keys.state)
        lidar = bus.publisher(bus.keys.lidar_occupancy)
        time.sleep(0.8)
        t0 = time.time_ns()
        goal.put(m.Goal(t0, 1, (50.0, 0.0, 2.0), 4.5, 1.0, None))
        time.sleep(0.2)
        state.put(m.VehicleState(t0, 1, (0.0, 0.0, 2.0), (4.0, 0.0, 0.0), 0.0, 0.0, 0.0, 0.0,
                                 True, "OFFBOARD"))
        assert wait_for(lambda: any(d.stamp_ns == t0 for d in decisions), 5)
        # THEN an occupancy 20 ms younger than the state, and no new state
        occ_stamp = t0 + 20_000_000
        n = 9
        lidar.put(m.SectorOccupancy(occ_stamp, 1, "lidar", math.pi / 2, (1 / n,) * n,
                                    (False,) * n, (0,) * n, (math.inf,) * n, (math.inf,) * n,
                                    np.full(360, np.inf, np.float32),
                                    np.full(360, np.inf, np.float32)))
        got = wait_for(lambda: any(d.stamp_ns == occ_stamp for d in decisions), 0.2)
    assert got == (decide_on == "any")
