"""foam-ros: scan, image, odometry and the command mirrored for ROS 2 tools on rmw_zenoh.

A ROS 2 machine running rmw_zenoh (Jazzy or later) on the same Zenoh network sees a node
``/foam`` publishing ``/scan``, ``/camera/image/compressed``, ``/odom`` and
``/foam/cmd_vel``: ``ros2 topic list``, ``ros2 topic echo /scan``, RViz. The key
expressions, attachments and liveliness tokens are rmw_zenoh's (:mod:`services.ros2.core`);
with ``ros.plain_keys`` the same CDR also goes on the topic names alone, the form
zenoh-bridge-ros2dds routes to a DDS-based ROS 2. Read only: nothing from ROS flows back
into the flight path.
"""

from __future__ import annotations

import hashlib
import time

from foam_common import messages as m
from foam_common.service import Service, service_main
from services.ros2 import core

NODE_ID = 0


class RosMirror(Service):
    """The ROS 2 mirror."""

    name = "ros"

    def setup(self) -> None:
        c = self.cfg.ros
        session = self.bus.session
        zid = str(session.info.zid())
        self.outputs: dict[str, tuple[object, object | None, bytes]] = {}
        # held for the session's life; closing the session withdraws them
        self._tokens = [session.liveliness().declare_token(
            core.node_token(c.domain_id, zid, NODE_ID, c.namespace, c.node_name))]
        for eid, (name, ros_type) in enumerate(
                ((c.scan_topic, "sensor_msgs/msg/LaserScan"),
                 (c.image_topic, "sensor_msgs/msg/CompressedImage"),
                 (c.odom_topic, "nav_msgs/msg/Odometry"),
                 (c.cmd_topic, "geometry_msgs/msg/TwistStamped")), start=1):
            topic = core.Topic(c.domain_id, name, ros_type)
            token = core.publisher_token(topic, zid, NODE_ID, eid, c.namespace, c.node_name)
            self._tokens.append(session.liveliness().declare_token(token))
            pub = session.declare_publisher(topic.keyexpr)
            plain = session.declare_publisher(topic.plain_keyexpr) if c.plain_keys else None
            # a GID unique per entity, from its token (rmw_zenoh hashes the token with
            # XXH3-128; subscribers only compare GIDs)
            gid = hashlib.blake2b(token.encode(), digest_size=16).digest()
            self.outputs[ros_type] = (pub, plain, gid)
        self.seq: dict[str, int] = {}
        self._last_image = 0.0
        k = self.keys
        self.bus.subscribe(k.scan, m.LidarScan, lambda s, _t: self._put(
            "sensor_msgs/msg/LaserScan", core.laser_scan(s, self.cfg.lidar.range_min_m),
            s.stamp_ns))
        self.bus.subscribe(k.image, m.Image, self._image)
        self.bus.subscribe(k.state, m.VehicleState, lambda s, _t: self._put(
            "nav_msgs/msg/Odometry", core.odometry(s), s.stamp_ns))
        self.bus.subscribe(k.command, m.VelocityCommand, lambda c_, _t: self._put(
            "geometry_msgs/msg/TwistStamped", core.twist_stamped(c_), c_.stamp_ns))
        self.mode.set("mirroring", f"ROS 2 domain {c.domain_id}, node "
                      f"{c.namespace or ''}/{c.node_name}")

    def _image(self, img: m.Image, _t: int) -> None:
        now = time.monotonic()
        if now - self._last_image < 1.0 / self.cfg.ros.image_hz:
            return
        self._last_image = now
        jpeg = img.to_jpeg(self.cfg.ros.jpeg_quality)
        self._put("sensor_msgs/msg/CompressedImage", core.compressed_image(img, jpeg),
                  img.stamp_ns)

    def _put(self, ros_type: str, cdr: bytes, stamp_ns: int) -> None:
        pub, plain, gid = self.outputs[ros_type]
        n = self.seq[ros_type] = self.seq.get(ros_type, 0) + 1
        pub.put(cdr, attachment=core.attachment(n, stamp_ns, gid))  # type: ignore[attr-defined]
        if plain is not None:
            plain.put(cdr)  # type: ignore[attr-defined]
        self.counters.add("published")

    def tick(self) -> None:
        self.shutdown.wait(0.1)



def main(argv: list[str] | None = None) -> int:
    return service_main(RosMirror, None, (), argv)


if __name__ == "__main__":
    raise SystemExit(main())
