"""The ROS 2 mirror's bytes, read back by an independent CDR implementation (rosbags), and
its key expressions against rmw_zenoh's documented formats."""

from __future__ import annotations

import math

import numpy as np
import pytest
import zenoh
import zenoh.ext as ze
from rosbags.typesys import Stores, get_typestore

from foam_common import messages as m
from services.ros2 import core

STORE = get_typestore(Stores.ROS2_JAZZY)


def read(cdr: bytes, ros_type: str):
    return STORE.deserialize_cdr(cdr, ros_type)


@pytest.mark.parametrize("ros_type", sorted(core.TYPES))
def test_the_type_hashes_are_jazzys(ros_type):
    assert core.TYPES[ros_type][1] == STORE.hash_rihs01(ros_type)
    pkg, _, name = ros_type.split("/")
    assert core.TYPES[ros_type][0] == f"{pkg}::msg::dds_::{name}_"


def test_a_laser_scan():
    ranges = np.array([1.5, np.inf, 0.0, 7.25], np.float32)
    scan = m.LidarScan(12_345_678_901, 3, -math.pi, 0.5, 40.0, ranges)
    msg = read(core.laser_scan(scan, 0.05), "sensor_msgs/msg/LaserScan")
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (12, 345_678_901)
    assert msg.header.frame_id == "base_link"
    assert msg.angle_min == pytest.approx(-math.pi) and msg.angle_increment == 0.5
    assert msg.angle_max == pytest.approx(-math.pi + 1.5)
    assert msg.range_min == pytest.approx(0.05) and msg.range_max == 40.0
    np.testing.assert_array_equal(msg.ranges, [1.5, np.inf, np.inf, 7.25])  # REP 117
    assert len(msg.intensities) == 0


def test_a_compressed_image():
    img = m.Image(5, 1, 4, 2, "mono8", bytes(8), math.pi / 2)
    msg = read(core.compressed_image(img, b"\xff\xd8jpeg\xff\xd9"),
               "sensor_msgs/msg/CompressedImage")
    assert msg.format == "jpeg" and bytes(msg.data) == b"\xff\xd8jpeg\xff\xd9"
    assert msg.header.frame_id == "camera_optical" and msg.header.stamp.nanosec == 5


def test_odometry_pose_in_the_world_twist_in_the_body():
    yaw = math.pi / 2  # nose north: an ENU velocity north is body forward
    s = m.VehicleState(2_000_000_000, 1, (1.0, 2.0, 3.0), (0.0, 4.0, 0.5), 0.0, 0.0, yaw, 0.3,
                       True, "OFFBOARD")
    msg = read(core.odometry(s), "nav_msgs/msg/Odometry")
    assert msg.header.frame_id == "world" and msg.child_frame_id == "base_link"
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    assert (p.x, p.y, p.z) == (1.0, 2.0, 3.0)
    assert (q.z, q.w) == pytest.approx((math.sin(yaw / 2), math.cos(yaw / 2)))
    v = msg.twist.twist.linear
    assert (v.x, v.y, v.z) == pytest.approx((4.0, 0.0, 0.5))
    assert msg.twist.twist.angular.z == pytest.approx(0.3)
    assert len(msg.pose.covariance) == 36


def test_a_command_and_a_hold():
    c = m.VelocityCommand(7, 1, 6, 3.0, math.pi / 2, 0.0, 2.0, False)
    msg = read(core.twist_stamped(c), "geometry_msgs/msg/TwistStamped")
    assert (msg.twist.linear.x, msg.twist.linear.y) == pytest.approx((0.0, 3.0))
    held = read(core.twist_stamped(m.VelocityCommand(7, 1, 6, 3.0, 0.0, 0.0, 2.0, True)),
                "geometry_msgs/msg/TwistStamped")
    assert held.twist.linear.x == 0.0


def test_keys_and_tokens_have_rmw_zenohs_shape():
    t = core.Topic(0, "/scan", "sensor_msgs/msg/LaserScan")
    assert t.keyexpr == ("0/scan/sensor_msgs::msg::dds_::LaserScan_/RIHS01_64c191398013af96509"
                         "d518dac71d5164f9382553fce5c1f8cca5be7924bd828")
    assert core.Topic(3, "/camera/image/compressed", "sensor_msgs/msg/CompressedImage"
                      ).keyexpr.startswith("3/camera/image/compressed/sensor_msgs::msg::dds_")
    assert t.plain_keyexpr == "scan"
    zid = "a1b2c3"
    assert core.node_token(0, zid, 0, "", "foam") == "@ros2_lv/0/a1b2c3/0/0/NN/%/%/foam"
    tok = core.publisher_token(t, zid, 0, 1, "", "foam")
    parts = tok.split("/")
    assert parts[:9] == ["@ros2_lv", "0", zid, "0", "1", "MP", "%", "%", "foam"]
    assert parts[9:] == ["%scan", "sensor_msgs::msg::dds_::LaserScan_", t.type_hash,
                         "::,:,:,:,,"]
    assert core.publisher_token(t, zid, 0, 1, "/uav1", "foam").split("/")[7] == "%uav1"


def test_the_attachment_is_zenoh_ext_serialisation():
    gid = bytes(range(16))
    want = ze.z_serialize((ze.Int64(42), ze.Int64(1_700_000_000_123), tuple(
        ze.UInt8(b) for b in gid))).to_bytes()
    assert core.attachment(42, 1_700_000_000_123, gid) == want
    seq, stamp, back = ze.z_deserialize(tuple[ze.Int64, ze.Int64, tuple[(ze.UInt8,) * 16]],
                                        zenoh.ZBytes(core.attachment(7, 5, gid)))
    assert (seq, stamp, bytes(back)) == (7, 5, gid)
