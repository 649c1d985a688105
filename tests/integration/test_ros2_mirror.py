"""foam-ros over the real router: what a ROS 2 machine on rmw_zenoh would receive."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
import zenoh
import zenoh.ext as ze
from rosbags.typesys import Stores, get_typestore

from foam_common import messages as m
from foam_common.bus import Bus, live_services
from foam_common.config import load_config
from services.ros2 import core
from tests.integration.procs import Procs, wait_for

pytestmark = pytest.mark.integration
STORE = get_typestore(Stores.ROS2_JAZZY)


def test_ros2_tools_would_see_the_node_its_topics_and_decodable_samples(tmp_path,
                                                                        router_endpoint):
    cfg = load_config(None, [f"zenoh.connect={router_endpoint}"])
    with Procs(router_endpoint, tmp_path) as procs, Bus.open(cfg, "t") as bus:
        procs.start("ros")
        assert wait_for(lambda: "ros" in live_services(bus.session, bus.keys, 0.5), 20), \
            procs.log("ros")
        got: dict[str, tuple[bytes, bytes | None]] = {}
        plain: dict[str, bytes] = {}

        def on(sample: zenoh.Sample) -> None:
            att = sample.attachment.to_bytes() if sample.attachment is not None else None
            got[str(sample.key_expr)] = (sample.payload.to_bytes(), att)

        sub = bus.session.declare_subscriber("0/**", on)
        sub_plain = bus.session.declare_subscriber(
            "scan", lambda s: plain.setdefault("scan", s.payload.to_bytes()))
        pubs = {k: bus.publisher(k) for k in (bus.keys.scan, bus.keys.state, bus.keys.command,
                                              bus.keys.image)}
        time.sleep(0.8)
        for i in range(1, 6):
            pubs[bus.keys.scan].put(m.LidarScan(i * 100_000_000, i, -math.pi, 2 * math.pi / 8,
                                                40.0, np.full(8, 4.0, np.float32)))
            pubs[bus.keys.state].put(m.VehicleState(i * 100_000_000, i, (1.0, 2.0, 2.0),
                                                    (3.0, 0.0, 0.0), 0.0, 0.0, 0.0, 0.0, True,
                                                    "OFFBOARD"))
            pubs[bus.keys.command].put(m.VelocityCommand(i * 100_000_000, i, 0, 2.0, 0.0, 0.0,
                                                         2.0, False))
            pubs[bus.keys.image].put(m.Image(i * 100_000_000, i, 32, 24, "mono8",
                                             bytes(range(256)) * 3, math.pi / 2))
            time.sleep(0.15)
        keys = {t: core.Topic(0, name, t).keyexpr for name, t in (
            ("/scan", "sensor_msgs/msg/LaserScan"), ("/odom", "nav_msgs/msg/Odometry"),
            ("/foam/cmd_vel", "geometry_msgs/msg/TwistStamped"),
            ("/camera/image/compressed", "sensor_msgs/msg/CompressedImage"))}
        assert wait_for(lambda: set(keys.values()) <= set(got) and "scan" in plain, 10), \
            (sorted(got), procs.log("ros"))
        tokens = [str(r.ok.key_expr) for r in bus.session.liveliness().get("@ros2_lv/0/**",
                                                                           timeout=2.0)
                  if r.ok is not None]
        sub.undeclare()
        sub_plain.undeclare()
    # every sample deserialises with an independent CDR implementation
    for ros_type, key in keys.items():
        payload, att = got[key]
        STORE.deserialize_cdr(payload, ros_type)
        seq, stamp, gid = ze.z_deserialize(tuple[ze.Int64, ze.Int64, tuple[(ze.UInt8,) * 16]],
                                           zenoh.ZBytes(att))
        assert seq >= 1 and stamp % 100_000_000 == 0 and len(gid) == 16
    scan = STORE.deserialize_cdr(got[keys["sensor_msgs/msg/LaserScan"]][0],
                                 "sensor_msgs/msg/LaserScan")
    assert list(scan.ranges) == [4.0] * 8
    assert STORE.deserialize_cdr(plain["scan"], "sensor_msgs/msg/LaserScan").range_max == 40.0
    odom = STORE.deserialize_cdr(got[keys["nav_msgs/msg/Odometry"]][0], "nav_msgs/msg/Odometry")
    assert odom.pose.pose.position.x == 1.0 and odom.twist.twist.linear.x == pytest.approx(3.0)
    # the node and its four publishers, as rmw_zenoh's graph cache reads them
    assert any(t.endswith("/NN/%/%/foam") for t in tokens), tokens
    publishers = [t for t in tokens if "/MP/" in t]
    assert len(publishers) == 4
    assert any(t.split("/")[9] == "%scan" for t in publishers)
