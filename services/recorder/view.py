"""FOAM's messages as Foxglove channels, for an MCAP file and a live WebSocket view alike.

:class:`FoxgloveView` takes each envelope as it came off the bus and logs, into one
``foxglove.Context`` (whose sinks are an MCAP writer, a WebSocket server or both):

- the envelope itself on a channel named by its key (message encoding ``msgpack``,
  log time = receive time; the source stamp is inside): the replayable truth;
- for viewing: ``/camera/image`` (CompressedImage) with ``/camera/annotations`` (sector
  edges and a band per sector coloured by its fused occupancy), ``/lidar/scan``
  (LaserScan in base_link), ``/tf`` (world→base_link from the state; base_link→camera
  optical), ``/vehicle/pose`` (PoseInFrame), ``/vehicle/path`` and ``/planner/sectors``
  (SceneUpdates: the path, the sector wedges and the chosen course), ``/world`` (the sim's
  obstacles), ``/log`` (link changes, episode results), and JSON for plots:
  ``/camera/occupancy``, ``/lidar/occupancy``, ``/planner/decision``, ``/planner/command``,
  ``/vehicle/state``.
"""

from __future__ import annotations

import itertools
import logging
import math
from typing import Any

import foxglove
import numpy as np
from foxglove import channels as fc
from foxglove import messages as fm
from foxglove.mcap import MCAPCompression, MCAPWriteOptions

from foam_common import messages as m
from foam_common.codec import DecodeError, decode, encode
from foam_common.frames import quaternion_xyzw
from foam_common.keys import Keys, SimKeys
from services.recorder import core

log = logging.getLogger(__name__)

ENVELOPE_ENCODING = "msgpack"  # the raw channels: FOAM's wire envelope, unchanged
SCHEMA_ENCODING = "foam"  # the envelope describes itself ({"v", "type", fields})
PATH_PERIOD_NS = 200_000_000  # the path line at 5 Hz is plenty for a viewer


def open_mcap(path: str, context: foxglove.Context, chunk_kb: int) -> foxglove.MCAPWriter:
    """An MCAP sink for ``context``: zstd chunks of ``chunk_kb``, so a killed writer loses
    at most its last chunk."""
    return foxglove.open_mcap(path, allow_overwrite=True, context=context, writer_options=(
        MCAPWriteOptions(compression=MCAPCompression.Zstd, chunk_size=chunk_kb * 1024)))


def _time(ns: int) -> fm.Timestamp:
    return fm.Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


def _color(rgba: tuple[float, float, float, float]) -> fm.Color:
    return fm.Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def _quat(q: tuple[float, float, float, float]) -> fm.Quaternion:
    return fm.Quaternion(x=q[0], y=q[1], z=q[2], w=q[3])


def _pose(xyz=(0.0, 0.0, 0.0), q=(0.0, 0.0, 0.0, 1.0)) -> fm.Pose:
    return fm.Pose(position=fm.Vector3(x=xyz[0], y=xyz[1], z=xyz[2]), orientation=_quat(q))


def _plain(v: Any) -> Any:
    """JSON for the plot channels: arrays as lists, non-finite numbers as None."""
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if isinstance(v, tuple | list):
        return [_plain(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, bytes):
        return None
    return v


class FoxgloveView:
    def __init__(self, context: foxglove.Context, vehicle_id: str, hfov_rad: float,
                 jpeg_quality: int = 80, world: bool = True) -> None:
        self.ctx, self.keys, self.hfov = context, Keys(vehicle_id), hfov_rad
        self.jpeg_quality = jpeg_quality
        self.raw: dict[str, foxglove.Channel] = {}
        ctx = context
        self.image = fc.CompressedImageChannel("/camera/image", context=ctx)
        self.annotations = fc.ImageAnnotationsChannel("/camera/annotations", context=ctx)
        self.scan = fc.LaserScanChannel("/lidar/scan", context=ctx)
        self.tf = fc.FrameTransformsChannel("/tf", context=ctx)
        self.pose = fc.PoseInFrameChannel("/vehicle/pose", context=ctx)
        self.scene_path = fc.SceneUpdateChannel("/vehicle/path", context=ctx)
        self.sectors = fc.SceneUpdateChannel("/planner/sectors", context=ctx)
        self.world = fc.SceneUpdateChannel("/world", context=ctx) if world else None
        self.log = fc.LogChannel("/log", context=ctx)
        self.json = {t: foxglove.Channel(t, schema={"type": "object", "title": f"foam.{name}"},
                                         context=ctx)
                     for t, name in (("/camera/occupancy", "SectorOccupancy"),
                                     ("/lidar/occupancy", "SectorOccupancy"),
                                     ("/planner/decision", "PlannerDecision"),
                                     ("/planner/command", "VelocityCommand"),
                                     ("/vehicle/state", "VehicleState"))}
        self.path = core.TrackLine()
        self._path_ns = 0
        self._image_wh: tuple[int, int] | None = None
        self._decision: m.PlannerDecision | None = None
        self._yaw = 0.0
        self.counters = core.DropCounter()

    # ------------------------------------------------------------ in

    def envelope(self, key: str, payload: bytes, recv_ns: int) -> None:
        """One sample as it came off the bus: recorded raw, and viewed if it decodes."""
        try:
            msg = decode(payload)
        except DecodeError:  # an unknown version or type: kept raw, not viewed
            msg = None
            self.counters.unknown += 1
        ch = self.raw.get(key)
        if ch is None:
            # the schema names the message type; its definition is foam_common/messages.py
            schema = foxglove.Schema(name=f"foam.{type(msg).__name__ if msg else 'envelope'}",
                                     encoding=SCHEMA_ENCODING, data=b"")
            ch = self.raw[key] = foxglove.Channel(key, schema=schema, context=self.ctx,
                                                  message_encoding=ENVELOPE_ENCODING)
        ch.log(payload, log_time=recv_ns)
        self.counters.written += 1
        self.counters.bytes_written += len(payload)
        if msg is None:
            return
        try:
            self.message(key, msg, recv_ns)
        except Exception:  # a view bug must not stop the recording
            log.exception("viewing %s failed", key)

    def message(self, key: str, msg: Any, t: int) -> None:
        if isinstance(msg, m.Image):
            self._image(msg, t)
        elif isinstance(msg, m.LidarScan):
            start, end, ranges = core.scan_for_view(msg.angle_min_rad, msg.angle_increment_rad,
                                                    msg.ranges_m)
            self.scan.log(fm.LaserScan(timestamp=_time(msg.stamp_ns), frame_id="base_link",
                                       pose=_pose(), start_angle=start, end_angle=end,
                                       ranges=ranges), log_time=t)
        elif isinstance(msg, m.VehicleState):
            self._state(msg, t)
        elif isinstance(msg, m.SectorOccupancy):
            self.json[f"/{msg.source}/occupancy"].log(self._dict(msg), log_time=t)
        elif isinstance(msg, m.PlannerDecision):
            self._decision = msg
            self.json["/planner/decision"].log(self._dict(msg), log_time=t)
        elif isinstance(msg, m.VelocityCommand):
            self.json["/planner/command"].log(self._dict(msg), log_time=t)
            self._sectors(msg, t)
        elif isinstance(msg, m.LinkStatus):
            self._log(t, fm.LogLevel.Warning if msg.link in ("hold", "lost") else fm.LogLevel.Info,
                      "mavlink", f"link {msg.link}: {msg.autopilot} {msg.mode} "
                      f"{'armed' if msg.armed else 'disarmed'}: {msg.reason}")
        elif isinstance(msg, m.EpisodeResult):
            self._log(t, fm.LogLevel.Info if msg.outcome == "success" else fm.LogLevel.Error,
                      "sim", f"episode {msg.world} seed {msg.world_seed}: {msg.outcome} in "
                      f"{msg.time_s:.1f} s, clearance {msg.min_clearance_m:.2f} m")
        elif isinstance(msg, m.EpisodeControl) and key == SimKeys.episode_started:
            self._log(t, fm.LogLevel.Info, "sim", f"episode {msg.command} {msg.world} seed "
                      f"{msg.world_seed}")
        elif isinstance(msg, m.WorldGeometry):
            self.show_world(msg, t)

    # ------------------------------------------------------------ the views

    @staticmethod
    def _dict(msg: Any) -> dict[str, Any]:
        return {k: _plain(v) for k, v in msg.__dict__.items()}

    def _log(self, t: int, level: Any, name: str, text: str) -> None:
        self.log.log(fm.Log(timestamp=_time(t), level=level, message=text, name=name), log_time=t)

    def _image(self, msg: m.Image, t: int) -> None:
        data = msg.to_jpeg(self.jpeg_quality)
        self._image_wh = (msg.width_px, msg.height_px)
        stamp = _time(msg.stamp_ns)
        self.image.log(fm.CompressedImage(timestamp=stamp, frame_id="camera_optical", data=data,
                                          format="jpeg"), log_time=t)
        d = self._decision
        if d is None:
            return
        w, h = self._image_wh
        cols = core.sector_boundary_columns(len(d.fused_occupancy), w, msg.hfov_rad)
        edges = [fm.Point2(x=float(u), y=float(y)) for u in cols for y in (0.0, float(h))]
        points = [fm.PointsAnnotation(timestamp=stamp, type=fm.PointsAnnotationType.LineList,
                                      points=edges, outline_color=_color((1, 1, 1, 0.6)),
                                      thickness=1.0)]
        top = max(max(d.fused_occupancy), 1e-9)
        band = 0.12 * h
        for k, (a, b) in enumerate(itertools.pairwise(cols)):
            rgba = core.occupancy_rgba(d.fused_occupancy[k] / top, d.blocked[k], 0.5)
            box = [fm.Point2(x=float(a), y=h - band), fm.Point2(x=float(b), y=h - band),
                   fm.Point2(x=float(b), y=float(h)), fm.Point2(x=float(a), y=float(h))]
            points.append(fm.PointsAnnotation(
                timestamp=stamp, type=fm.PointsAnnotationType.LineLoop, points=box,
                outline_color=_color((1, 1, 1, 1) if k == d.chosen_sector else rgba),
                fill_color=_color(rgba), thickness=3.0 if k == d.chosen_sector else 1.0))
        self.annotations.log(fm.ImageAnnotations(points=points), log_time=t)

    def _state(self, s: m.VehicleState, t: int) -> None:
        self._yaw = s.yaw_rad
        stamp = _time(s.stamp_ns)
        q = quaternion_xyzw(s.roll_rad, s.pitch_rad, s.yaw_rad)
        pos = s.position_enu_m
        self.tf.log(fm.FrameTransforms(transforms=[
            fm.FrameTransform(timestamp=stamp, parent_frame_id="world", child_frame_id="base_link",
                              translation=fm.Vector3(x=pos[0], y=pos[1], z=pos[2]),
                              rotation=_quat(q)),
            fm.FrameTransform(timestamp=stamp, parent_frame_id="base_link",
                              child_frame_id="camera_optical", translation=fm.Vector3(),
                              rotation=_quat(core.CAMERA_OPTICAL_QUATERNION))]),
            log_time=t)
        self.pose.log(fm.PoseInFrame(timestamp=stamp, frame_id="world", pose=_pose(pos, q)),
                      log_time=t)
        self.json["/vehicle/state"].log({**self._dict(s), "speed_m_s": math.hypot(
            *s.velocity_enu_m_s[:2])}, log_time=t)
        if self.path.add(pos) and t - self._path_ns >= PATH_PERIOD_NS:
            self._path_ns = t
            line = fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip, pose=_pose(),
                                    thickness=0.08, color=_color((0.2, 0.6, 1.0, 1.0)),
                                    points=[fm.Point3(x=x, y=y, z=z) for x, y, z in
                                            self.path.points])
            self.scene_path.log(fm.SceneUpdate(entities=[fm.SceneEntity(
                timestamp=stamp, frame_id="world", id="path", lines=[line])]), log_time=t)

    def _sectors(self, cmd: m.VelocityCommand, t: int) -> None:
        d = self._decision
        if d is None:
            return
        stamp = _time(cmd.stamp_ns)
        tris = [fm.TriangleListPrimitive(pose=_pose(), color=_color(rgba), points=[
            fm.Point3(x=p[0], y=p[1], z=p[2]) for p in pts])
            for pts, rgba in core.sector_wedges(d.fused_occupancy, d.blocked, self.hfov)]
        course = cmd.course_rad - self._yaw  # the command is ENU; the wedges ride base_link
        arrow = fm.ArrowPrimitive(pose=_pose(q=quaternion_xyzw(0, 0, course)),
                                  shaft_length=max(0.5, cmd.speed_m_s), shaft_diameter=0.08,
                                  head_length=0.4, head_diameter=0.25,
                                  color=_color((1.0, 1.0, 1.0, 0.9)))
        self.sectors.log(fm.SceneUpdate(entities=[fm.SceneEntity(
            timestamp=stamp, frame_id="base_link", id="sectors", frame_locked=True,
            triangles=tris, arrows=[arrow])]), log_time=t)

    def show_world(self, w: m.WorldGeometry, t: int) -> None:
        """The sim's obstacles, as it published them at the episode's start."""
        if self.world is None:
            return
        bark, brick, glass = (0.45, 0.3, 0.2, 1.0), (0.6, 0.35, 0.3, 1.0), (0.6, 0.8, 1.0, 0.35)
        cylinders = [fm.CylinderPrimitive(
            pose=_pose((x, y, h / 2)), color=_color(bark), size=fm.Vector3(x=2 * r, y=2 * r, z=h),
            bottom_scale=1.0, top_scale=1.0) for x, y, r, h in w.rows("cylinders").tolist()]
        for x, y, z, yaw, length, r in w.rows("limbs").tolist():  # from the trunk along yaw
            mid = (x + 0.5 * length * math.cos(yaw), y + 0.5 * length * math.sin(yaw), z)
            cylinders.append(fm.CylinderPrimitive(
                pose=_pose(mid, quaternion_xyzw(0.0, math.pi / 2, yaw)), color=_color(bark),
                bottom_scale=1.0, top_scale=1.0, size=fm.Vector3(x=2 * r, y=2 * r, z=length)))
        cubes = [fm.CubePrimitive(
            pose=_pose((x, y, h / 2), quaternion_xyzw(0, 0, yaw)),
            size=fm.Vector3(x=sx, y=sy, z=h), color=_color(glass if dark else brick))
            for x, y, sx, sy, h, yaw, dark in w.rows("boxes").tolist()]
        goal = fm.SpherePrimitive(pose=_pose(tuple(w.goal_enu_m)),
                                  size=fm.Vector3(x=0.6, y=0.6, z=0.6),
                                  color=_color((0.1, 0.9, 0.2, 0.8)))
        self.world.log(fm.SceneUpdate(entities=[fm.SceneEntity(
            timestamp=_time(t), frame_id="world", id="world", cylinders=cylinders, cubes=cubes,
            spheres=[goal])]), log_time=t)


class EpisodeRecording:
    """One in-process episode to an MCAP file and/or a live view (``foam evaluate --record``,
    ``foam sim --inproc --record/--view``): the envelopes the services would have put on the
    bus, on their keys, at sim time, with the same views."""

    def __init__(self, path: str, vehicle_id: str, hfov_rad: float, jpeg_quality: int = 80,
                 chunk_kb: int = 256, view_port: int = 0) -> None:
        self.path = path
        self.ctx = foxglove.Context()
        self.writer = open_mcap(path, self.ctx, chunk_kb) if path else None
        self.server = foxglove.start_server(name="foam sim", port=view_port, context=self.ctx) \
            if view_port else None
        self.view = FoxgloveView(self.ctx, vehicle_id, hfov_rad, jpeg_quality)

    def tap(self, key: str, msg: Any) -> None:
        self.view.envelope(key, encode(msg), msg.stamp_ns)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
        if self.server is not None:
            self.server.stop()
