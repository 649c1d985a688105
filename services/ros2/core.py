"""FOAM's messages as ROS 2 messages on rmw_zenoh's key space: pure, bytes out.

- **CDR** (XCDR1, little endian, what ROS 2 puts on the wire): a 4-byte encapsulation
  header ``00 01 00 00``, then each field aligned to its own size counted from after the
  header; strings as a u32 length including the NUL, the bytes and the NUL; sequences as a
  u32 count then the elements; fixed arrays as the elements alone.
- **rmw_zenoh** (ROS 2 Jazzy and later, its design and ``liveliness_utils.cpp``): a topic's
  data key is ``<domain>/<topic without the leading slash>/<dds type>/<type hash>``, e.g.
  ``0/scan/sensor_msgs::msg::dds_::LaserScan_/RIHS01_64c1…``; each sample carries an
  attachment of the zenoh-ext serialisation of (sequence number i64, source timestamp i64
  in ns, the publisher's 16-byte GID); every node and publisher holds a liveliness token
  ``@ros2_lv/<domain>/<zid>/<node id>/<entity id>/<NN|MP>/<enclave>/<namespace>/<node>``
  ``[/<topic>/<type>/<hash>/<qos>]`` with ``/`` inside a name written ``%`` and the QoS as
  rmw_zenoh writes the default profile, ``::,:,:,:,,``.
- The **plain form** zenoh-bridge-ros2dds routes: the topic name as the key, CDR payload.

The type hashes (REP 2011, RIHS01) are those of ROS 2 Jazzy's message definitions; the
tests recompute them with ``rosbags``.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np

from foam_common import messages as m
from foam_common.frames import enu_from_flu, quaternion_xyzw

ENCAPSULATION_CDR_LE = b"\x00\x01\x00\x00"
ADMIN_SPACE = "@ros2_lv"
DEFAULT_QOS = "::,:,:,:,,"  # rmw_qos_profile_default: every field at its default

# ROS type -> (rmw_zenoh's DDS type name, RIHS01 type hash of ROS 2 Jazzy)
TYPES = {
    "sensor_msgs/msg/LaserScan": (
        "sensor_msgs::msg::dds_::LaserScan_",
        "RIHS01_64c191398013af96509d518dac71d5164f9382553fce5c1f8cca5be7924bd828"),
    "sensor_msgs/msg/CompressedImage": (
        "sensor_msgs::msg::dds_::CompressedImage_",
        "RIHS01_15640771531571185e2efc8a100baf923961a4d15d5569652e6cb6691e8e371a"),
    "nav_msgs/msg/Odometry": (
        "nav_msgs::msg::dds_::Odometry_",
        "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0"),
    "geometry_msgs/msg/TwistStamped": (
        "geometry_msgs::msg::dds_::TwistStamped_",
        "RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64"),
}


class CdrWriter:
    def __init__(self) -> None:
        self.buf = bytearray()

    def _align(self, n: int) -> None:
        self.buf += b"\x00" * (-len(self.buf) % n)

    def prim(self, fmt: str, *values: float) -> None:
        size = struct.calcsize("<" + fmt[0])
        self._align(size)
        self.buf += struct.pack("<" + fmt, *values)

    def string(self, s: str) -> None:
        data = s.encode() + b"\x00"
        self.prim("I", len(data))
        self.buf += data

    def seq(self, fmt: str, values: np.ndarray | bytes) -> None:
        self.prim("I", len(values))
        if len(values):
            if isinstance(values, bytes | bytearray):
                self.buf += values
            else:
                self._align(struct.calcsize("<" + fmt))
                self.buf += np.asarray(values, dtype="<" + fmt).tobytes()

    def header(self, stamp_ns: int, frame_id: str) -> None:
        self.prim("iI", stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000)
        self.string(frame_id)

    def bytes(self) -> bytes:
        return ENCAPSULATION_CDR_LE + bytes(self.buf)


def laser_scan(scan: m.LidarScan, range_min_m: float, frame_id: str = "base_link") -> bytes:
    """sensor_msgs/LaserScan; "no return" (0, NaN) as +inf (REP 117)."""
    r = np.asarray(scan.ranges_m, dtype=np.float32)
    r = np.where(np.isfinite(r) & (r > 0), r, np.float32(np.inf))
    w = CdrWriter()
    w.header(scan.stamp_ns, frame_id)
    n = len(r)
    w.prim("fffffff", scan.angle_min_rad, scan.angle_min_rad + scan.angle_increment_rad * (n - 1),
           scan.angle_increment_rad, 0.0, 0.0, range_min_m, scan.range_max_m)
    w.seq("f", r)
    w.seq("f", np.zeros(0, np.float32))
    return w.bytes()


def compressed_image(image: m.Image, jpeg: bytes, frame_id: str = "camera_optical") -> bytes:
    """sensor_msgs/CompressedImage (``format`` "jpeg")."""
    w = CdrWriter()
    w.header(image.stamp_ns, frame_id)
    w.string("jpeg")
    w.seq("B", jpeg)
    return w.bytes()


def odometry(s: m.VehicleState, frame_id: str = "world", child: str = "base_link") -> bytes:
    """nav_msgs/Odometry: the pose in ``frame_id`` (ENU), the twist in the child frame (FLU),
    as the message's definition asks; covariances unknown (zero)."""
    rot = enu_from_flu(s.roll_rad, s.pitch_rad, s.yaw_rad)
    v_body = rot.T @ np.asarray(s.velocity_enu_m_s)
    w = CdrWriter()
    w.header(s.stamp_ns, frame_id)
    w.string(child)
    w.prim("ddd", *s.position_enu_m)
    w.prim("dddd", *quaternion_xyzw(s.roll_rad, s.pitch_rad, s.yaw_rad))
    w.prim("d" * 36, *([0.0] * 36))
    w.prim("ddd", *v_body)
    w.prim("ddd", 0.0, 0.0, s.yaw_rate_rad_s)
    w.prim("d" * 36, *([0.0] * 36))
    return w.bytes()


def twist_stamped(c: m.VelocityCommand, frame_id: str = "world") -> bytes:
    """geometry_msgs/TwistStamped: the commanded horizontal velocity in ENU (zero for a
    hold); the yaw target has no field in a twist and is left out."""
    speed = 0.0 if c.hold else c.speed_m_s
    w = CdrWriter()
    w.header(c.stamp_ns, frame_id)
    w.prim("ddd", speed * math.cos(c.course_rad), speed * math.sin(c.course_rad), 0.0)
    w.prim("ddd", 0.0, 0.0, 0.0)
    return w.bytes()


def mangle(name: str) -> str:
    return name.replace("/", "%")


@dataclass(frozen=True)
class Topic:
    """One mirrored topic on rmw_zenoh."""

    domain_id: int
    name: str  # /scan
    ros_type: str  # sensor_msgs/msg/LaserScan

    @property
    def dds_type(self) -> str:
        return TYPES[self.ros_type][0]

    @property
    def type_hash(self) -> str:
        return TYPES[self.ros_type][1]

    @property
    def keyexpr(self) -> str:
        return f"{self.domain_id}/{self.name.strip('/')}/{self.dds_type}/{self.type_hash}"

    @property
    def plain_keyexpr(self) -> str:
        """zenoh-bridge-ros2dds's form: the topic name, without the leading slash."""
        return self.name.strip("/")


def node_token(domain_id: int, zid: str, node_id: int, namespace: str, node: str,
               enclave: str = "/") -> str:
    return "/".join((ADMIN_SPACE, str(domain_id), zid, str(node_id), str(node_id), "NN",
                     mangle(enclave), mangle(namespace or "/"), mangle(node)))


def publisher_token(topic: Topic, zid: str, node_id: int, entity_id: int, namespace: str,
                    node: str, enclave: str = "/") -> str:
    return "/".join((ADMIN_SPACE, str(topic.domain_id), zid, str(node_id), str(entity_id), "MP",
                     mangle(enclave), mangle(namespace or "/"), mangle(node),
                     mangle(topic.name), mangle(topic.dds_type), mangle(topic.type_hash),
                     DEFAULT_QOS))


def attachment(sequence_number: int, source_timestamp_ns: int, gid: bytes) -> bytes:
    """The zenoh-ext serialisation of (i64, i64, [u8; 16]): two little-endian i64 and the
    16 bytes as they are (a fixed-size array has no length prefix)."""
    if len(gid) != 16:
        raise ValueError("a GID is 16 bytes")
    return struct.pack("<qq", sequence_number, source_timestamp_ns) + gid
