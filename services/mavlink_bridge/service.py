"""foam-mavlink: planner commands to PX4/ArduPilot, autopilot telemetry to the graph.

The link's logic is :class:`LinkCore` (link.py, pure); this shell opens the connection
(serial, UDP, TCP or a .tlog to replay), turns pymavlink messages into the core's calls
and the core's actions into MAVLink bytes and bus messages.
"""

from __future__ import annotations

import argparse
import contextlib
import time
from pathlib import Path

from foam_common import messages as m
from foam_common.bus import Latest
from foam_common.config import FoamConfig
from foam_common.mavlink_wire import mavutil
from foam_common.runtime import now_ns
from foam_common.service import Service, service_main
from services.mavlink_bridge import core
from services.mavlink_bridge.link import (
    Action,
    Count,
    LinkChanged,
    LinkCore,
    Log,
    PublishState,
    SendCommand,
    SendHeartbeat,
    SendObstacleDistance,
    SendSetpoint,
    SendTimesync,
)

REOPEN_BACKOFF_S = (0.5, 1.0, 2.0, 4.0, 5.0)
REPLAY_WAIT_S = 3.0  # before replaying, for a subscriber to the state to appear


def load_signing_key(path: str) -> bytes:
    """The MAVLink 2 signing key: 32 bytes written as 64 hex digits."""
    try:
        text = Path(path).read_text().strip()
    except OSError as exc:
        raise SystemExit(f"bridge.signing_key_file = {path!r}: {exc.strerror}") from None
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != 32:
        raise SystemExit(f"bridge.signing_key_file = {path!r}: must hold 64 hex digits "
                         f"(32 bytes), e.g. from: python -c \"import secrets; "
                         f"print(secrets.token_hex(32))\"")
    return key


class BridgeService(Service):
    """The MAVLink bridge: pymavlink in and out around :class:`LinkCore`."""

    name = "mavlink"

    @classmethod
    def preflight(cls, cfg: FoamConfig) -> None:
        if cfg.bridge.signing_key_file:
            load_signing_key(cfg.bridge.signing_key_file)

    def setup(self) -> None:
        self.command: Latest[m.VelocityCommand] = self.bus.latest(self.keys.command,
                                                                  m.VelocityCommand)
        self.decision: Latest[m.PlannerDecision] = self.bus.latest(self.keys.decision,
                                                                   m.PlannerDecision)
        self.scan: Latest[m.LidarScan] = self.bus.latest(self.keys.scan, m.LidarScan)
        self.state_out = self.bus.publisher(self.keys.state, lossless=self.cfg.bridge.replay)
        self.link_out = self.bus.publisher(self.keys.link)
        self.conn = None
        self._backoff = 0
        self._next_open = 0.0
        key_file = self.cfg.bridge.signing_key_file
        self.signing_key = load_signing_key(key_file) if key_file else None  # checked already
        self.core = LinkCore(self.cfg.bridge)
        self._status_seq = 0
        self._command_version = 0
        self._replay_t0: tuple[float, float] | None = None
        self.mode.set("connecting")

    # ------------------------------------------------------------ the link

    def _open(self) -> bool:
        c = self.cfg.bridge
        if time.monotonic() < self._next_open:
            return False
        try:
            conn = mavutil.mavlink_connection(
                c.connection, baud=c.baud, source_system=c.source_system,
                source_component=c.source_component, autoreconnect=True)
        except Exception as exc:  # a missing serial port, a bad address
            delay = self._schedule_reopen()
            self._do(self.core.set_link("connecting", f"{c.connection}: {exc}; retrying in "
                                                      f"{delay:.1f} s"))
            return False
        if self.signing_key is not None:
            # sign what we send; what arrives unsigned or wrongly signed becomes BAD_DATA
            conn.setup_signing(self.signing_key, sign_outgoing=True)
        self.conn = conn
        self._backoff = 0
        self._do(self.core.set_link("waiting", f"{c.connection} open, waiting for a heartbeat"))
        return True

    def _schedule_reopen(self) -> float:
        """The next open attempt after a growing delay; the delay, for the log."""
        delay = REOPEN_BACKOFF_S[min(self._backoff, len(REOPEN_BACKOFF_S) - 1)]
        self._backoff += 1
        self._next_open = time.monotonic() + delay
        return delay

    def tick(self) -> None:
        if self.conn is None and not self._open():
            self.shutdown.wait(0.1)
            return
        try:
            if self.cfg.bridge.replay:
                self._replay_tick()
            else:
                self._link_tick()
        except OSError as exc:  # pyserial's SerialException too: the port vanished
            # close, forget the autopilot, reopen with backoff; meanwhile nothing is
            # streamed, so the autopilot's own offboard/guided loss failsafe governs
            with contextlib.suppress(Exception):
                self.conn.close()  # type: ignore[union-attr]
            self.conn = None
            self.counters.add("link_errors")
            delay = self._schedule_reopen()
            self._do(self.core.set_link("connecting", f"link lost ({exc}); reopening in "
                                                      f"{delay:.1f} s"))
            self.core.reset()

    def _link_tick(self) -> None:
        self._receive()
        now = time.monotonic()
        cmd, version = self.command.take()
        fresh, self._command_version = version != self._command_version, version
        age = self.command.age_s if cmd else 0.0
        self._do(self.core.tick(now, cmd, age, fresh, self.decision.get(), self.scan.get()))
        if self.core.target is None:
            self.shutdown.wait(0.02)
            return
        self.command.new.clear()
        period = 1.0 / self.cfg.bridge.setpoint_hz
        self.command.new.wait(max(0.0, period - (time.monotonic() - now)) / 2)

    def _receive(self) -> None:
        for _ in range(200):
            msg = self.conn.recv_match(blocking=False)
            if msg is None:
                return
            if msg.get_type() == "BAD_DATA":
                self.counters.add("rejected")
                continue
            self.counters.add("received")
            self._on_message(msg)

    def _on_message(self, msg) -> None:
        t, c = msg.get_type(), self.core
        if t == "HEARTBEAT":
            self._do(c.on_heartbeat(time.monotonic(), msg.autopilot, msg.get_srcSystem(),
                                    msg.get_srcComponent(), msg.base_mode, msg.custom_mode))
        elif t == "LOCAL_POSITION_NED":
            self._do(c.on_local_position(now_ns(), (msg.x, msg.y, msg.z),
                                         (msg.vx, msg.vy, msg.vz)))
        elif t == "ATTITUDE":
            c.on_attitude(msg.roll, msg.pitch, msg.yaw, msg.yawspeed)
        elif t == "COMMAND_ACK":
            self._do(c.on_command_ack(msg.command, msg.result))
        elif t == "TIMESYNC":
            c.on_timesync(time.monotonic(), msg.tc1, msg.ts1)

    def _do(self, actions: list[Action]) -> None:
        """Carry out what the core decided: encode, send, publish, log, count."""
        mav, target = self.conn.mav if self.conn else None, self.core.target
        for a in actions:
            if isinstance(a, SendHeartbeat):
                mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                   mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            elif isinstance(a, SendTimesync):
                mav.timesync_send(0, a.ts1)
            elif isinstance(a, SendCommand):
                mav.command_long_send(target[0], target[1], a.command, 0, *a.params)
            elif isinstance(a, SendSetpoint):
                sp = a.setpoint
                mav.set_position_target_local_ned_send(
                    a.time_boot_ms, target[0], target[1], mavutil.mavlink.MAV_FRAME_LOCAL_NED,
                    sp.type_mask, 0, 0, 0, sp.vx_ned, sp.vy_ned, sp.vz_ned, 0, 0, 0,
                    sp.yaw_ned, 0)
                if a.command_stamp_ns is not None:
                    self.counters.add(core.wire_age_bucket(now_ns() - a.command_stamp_ns))
            elif isinstance(a, SendObstacleDistance):
                mav.obstacle_distance_send(
                    int(time.time() * 1e6), mavutil.mavlink.MAV_DISTANCE_SENSOR_LASER,
                    a.distances_cm, core.OBSTACLE_INCREMENT_DEG, a.min_cm, a.max_cm,
                    float(core.OBSTACLE_INCREMENT_DEG), 0.0, mavutil.mavlink.MAV_FRAME_BODY_FRD)
            elif isinstance(a, PublishState):
                self.state_out.put(a.state)
            elif isinstance(a, LinkChanged):
                self.mode.set(a.link, a.reason)
                self._status_seq += 1
                self.link_out.put(m.LinkStatus(now_ns(), self._status_seq, a.link, a.autopilot,
                                               a.mode[:32], a.armed, a.reason[:200]))
            elif isinstance(a, Log):
                self.log.log(a.level, "%s", a.text)
            elif isinstance(a, Count):
                self.counters.add(a.counter)

    # ------------------------------------------------------------ replay

    def _replay_tick(self) -> None:
        """A recorded log as the link: publish its state, send nothing."""
        if self._replay_t0 is None:  # a replay is over in moments: wait for a reader
            end = time.monotonic() + REPLAY_WAIT_S
            while not self.state_out.has_subscribers and time.monotonic() < end:
                self.shutdown.wait(0.05)
        msg = self.conn.recv_match(type=["HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE"],
                                   blocking=False)
        if msg is None:
            self._do(self.core.set_link("replay", "end of the log"))
            self.shutdown.set()
            return
        self._do(self.core.set_link("replay", f"replaying {self.cfg.bridge.connection}"))
        stamp = getattr(msg, "_timestamp", None)
        rate = self.cfg.bridge.replay_rate
        if self._replay_t0 is None:
            self._replay_t0 = (stamp or 0.0, time.monotonic())
        if rate > 0 and stamp is not None:
            due = self._replay_t0[1] + (stamp - self._replay_t0[0]) / rate
            self.shutdown.wait(max(0.0, due - time.monotonic()))
        self._on_message(msg)

    def close(self) -> None:
        if self.conn is not None:
            self.conn.close()


def add_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--connection", help="serial device, udpin:/udpout:/tcp: address, or .tlog")
    p.add_argument("--baud", type=int, help="serial baud rate")
    p.add_argument("--replay", action="store_true", help="the connection is a recorded log")
    p.add_argument("--rate", type=float, help="replay speed (0 = as fast as possible)")
    p.add_argument("--arm", action="store_true", help="arm and take off at start")
    p.add_argument("--takeoff", type=float, metavar="H", help="takeoff altitude [m]")
    p.add_argument("--land-on-arrival", action="store_true")


FLAGS = (("connection", "bridge.connection"), ("baud", "bridge.baud"),
         ("rate", "bridge.replay_rate"), ("takeoff", "bridge.takeoff_m"),
         ("replay", "bridge.replay"), ("arm", "bridge.arm"),
         ("land_on_arrival", "bridge.land_on_arrival"))


def main(argv: list[str] | None = None) -> int:
    return service_main(BridgeService, add_args, FLAGS, argv)


if __name__ == "__main__":
    raise SystemExit(main())
