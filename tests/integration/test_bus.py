"""Typed pub/sub over two real Zenoh sessions on loopback, through an embedded router."""

from __future__ import annotations

import math
import time

import numpy as np

from foam_common import messages as m
from foam_common.bus import Bus, live_services, query_status
from foam_common.config import load_config


def wait_for(pred, timeout_s: float = 5.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.02)
    return pred()


def client_config(endpoint: str, mode: str = "client"):
    return load_config(overrides=[f"zenoh.mode={mode}", f"zenoh.connect={endpoint}"], env={})


def test_typed_messages_cross_between_two_sessions(router_endpoint):
    a = Bus.open(client_config(router_endpoint), "pub")
    b = Bus.open(client_config(router_endpoint, "peer"), "sub")
    try:
        got: list = []
        b.subscribe(b.keys.scan, m.LidarScan, lambda msg, t: got.append(msg))
        state_slot = b.latest(b.keys.state, m.VehicleState)
        time.sleep(0.3)
        scan = m.LidarScan(5, 1, -math.pi, 0.1, 40.0, np.arange(10, dtype=np.float32))
        a.publisher(a.keys.scan).put(scan)
        pub = a.publisher(a.keys.state, lossless=True)  # a live stream may drop one under load
        for i in range(5):
            pub.put(m.VehicleState(i, i, (float(i), 0.0, 2.0), (0.0, 0.0, 0.0), 0.0, 0.0, 0.0,
                                   0.0, True, "OFFBOARD"))
        assert wait_for(lambda: got and state_slot.get() is not None
                        and state_slot.get().seq == 4)
        assert got[0] == scan
        assert state_slot.take()[1] == 5  # every put counted, only the newest kept
    finally:
        a.close()
        b.close()


def test_malformed_samples_are_counted_and_dropped(router_endpoint):
    a = Bus.open(client_config(router_endpoint), "pub")
    b = Bus.open(client_config(router_endpoint), "sub")
    try:
        slot = b.latest(b.keys.goal, m.Goal)
        time.sleep(0.3)
        raw = a.session.declare_publisher(a.keys.goal)
        for junk in (b"", b"\xff\x00garbage", b"\x81\xa1v\x01"):
            raw.put(junk)
        a.publisher(a.keys.goal).put(m.Goal(1, 1, (1.0, 2.0, 2.0), 3.0, 1.0, None))
        assert wait_for(lambda: slot.get() is not None)
        assert wait_for(lambda: b.counters.rejected == 3)
        assert b.counters.received == 1
        raw.undeclare()
    finally:
        a.close()
        b.close()


def test_liveliness_and_status_queries(router_endpoint):
    svc = Bus.open(client_config(router_endpoint), "camera")
    tool = Bus.open(client_config(router_endpoint), "cli")
    try:
        svc.announce(lambda: {"mode": "tracking"})
        assert wait_for(lambda: "camera" in live_services(tool.session, tool.keys, 1.0))
        status = query_status(tool.session, tool.keys, 2.0)
        assert status and status[0]["service"] == "camera" and status[0]["mode"] == "tracking"
        assert "rejected" in status[0]["counters"]
        svc.close()
        assert wait_for(lambda: "camera" not in live_services(tool.session, tool.keys, 1.0))
    finally:
        svc.close()
        tool.close()
