"""foam-mavlink: planner commands to PX4/ArduPilot, autopilot telemetry to the graph."""

from __future__ import annotations

import argparse
import contextlib
import time
from pathlib import Path

from foam_common import messages as m
from foam_common.bus import Latest
from foam_common.config import FoamConfig
from foam_common.mavlink_wire import mavutil
from foam_common.runtime import NS_PER_S, now_ns
from foam_common.service import Service, service_main
from services.mavlink_bridge import core

REOPEN_BACKOFF_S = (0.5, 1.0, 2.0, 4.0, 5.0)
HEARTBEAT_PERIOD_S = 1.0
LINK_LOST_S = 5.0  # about 5 missed autopilot heartbeats
OFFBOARD_AFTER_S = 1.2  # PX4 wants setpoints streaming for more than a second first
MODE_RETRY_S = 2.0
OBSTACLE_PERIOD_S = 0.1
MAV_RESULT_ACCEPTED = 0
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
    """The MAVLink bridge."""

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
        self.reset_link()
        self._status_seq = 0
        self.link = "connecting"
        self.mode.set("connecting")

    def reset_link(self) -> None:
        self.target: tuple[int, int] | None = None
        self.autopilot = self.cfg.bridge.autopilot if self.cfg.bridge.autopilot != "auto" \
            else ""
        self.ap_mode = ""
        self.armed = False
        self.last_heartbeat_rx = 0.0
        self.last_heartbeat_tx = 0.0
        self.last_setpoint_tx = 0.0
        self.last_obstacle_tx = 0.0
        self.streaming_since: float | None = None
        self.last_mode_request = 0.0
        self.intervals_set = False
        self.hold_requested = False
        self.landing = False
        self.takeoff_done = False
        self.pos_ned = self.vel_ned = None
        self.att: tuple[float, float, float, float] | None = None
        self.home: tuple[float, float] | None = None
        self.state: m.VehicleState | None = None
        self.acks: dict[int, int] = {}
        self._state_seq = 0
        self._command_version = 0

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
            self.set_link("connecting", f"{c.connection}: {exc}; retrying in {delay:.1f} s")
            return False
        if self.signing_key is not None:
            # sign what we send; what arrives unsigned or wrongly signed becomes BAD_DATA
            conn.setup_signing(self.signing_key, sign_outgoing=True)
        self.conn = conn
        self._backoff = 0
        self.set_link("waiting", f"{c.connection} open, waiting for a heartbeat")
        return True

    def set_link(self, link: str, reason: str) -> None:
        if link == self.link:
            return
        self.link = link
        self.mode.set(link, reason)
        self._status_seq += 1
        self.link_out.put(m.LinkStatus(now_ns(), self._status_seq, link, self.autopilot or "?",
                                       self.ap_mode[:32], self.armed, reason[:200]))

    # ------------------------------------------------------------ the loop

    def tick(self) -> None:
        if self.conn is None and not self._open():
            self.shutdown.wait(0.1)
            return
        try:
            self._link_tick()
        except OSError as exc:  # pyserial's SerialException too: the port vanished
            self._link_failed(exc)

    def _link_failed(self, exc: OSError) -> None:
        """Close, forget the autopilot, reopen with backoff; meanwhile nothing is streamed,
        so the autopilot's own offboard/guided loss failsafe governs."""
        with contextlib.suppress(Exception):
            self.conn.close()  # type: ignore[union-attr]
        self.conn = None
        self.counters.add("link_errors")
        delay = self._schedule_reopen()
        self.set_link("connecting", f"link lost ({exc}); reopening in {delay:.1f} s")
        self.reset_link()

    def _schedule_reopen(self) -> float:
        """The next open attempt after a growing delay; the delay, for the log."""
        delay = REOPEN_BACKOFF_S[min(self._backoff, len(REOPEN_BACKOFF_S) - 1)]
        self._backoff += 1
        self._next_open = time.monotonic() + delay
        return delay

    def _link_tick(self) -> None:
        c = self.cfg.bridge
        if c.replay:
            self._replay_tick()
            return
        self._receive()
        now = time.monotonic()
        if now - self.last_heartbeat_tx >= HEARTBEAT_PERIOD_S:  # from the setpoint loop
            self.last_heartbeat_tx = now
            self.conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                         mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        if self.target is None:
            self.shutdown.wait(0.02)
            return
        if now - self.last_heartbeat_rx > LINK_LOST_S:
            self.set_link("waiting", "autopilot heartbeat lost")
            self.reset_link()
            return
        if not self.intervals_set:
            self._request_telemetry()
        _, version = self.command.take()
        fresh = version != self._command_version  # a new command goes out at once ...
        if fresh or now - self.last_setpoint_tx >= 1.0 / c.setpoint_hz:  # ... else the stream
            self._command_version = version
            self.last_setpoint_tx = now
            self._setpoint(now)
        if c.obstacle_distance and now - self.last_obstacle_tx >= OBSTACLE_PERIOD_S:
            self.last_obstacle_tx = now
            self._obstacle_distance()
        self.command.new.clear()
        self.command.new.wait(max(0.0, 1.0 / c.setpoint_hz - (time.monotonic() - now)) / 2)

    def _receive(self) -> None:
        for _ in range(200):
            msg = self.conn.recv_match(blocking=False)
            if msg is None:
                return
            t = msg.get_type()
            if t == "BAD_DATA":
                self.counters.add("rejected")
                continue
            self.counters.add("received")
            if t == "HEARTBEAT":
                self._on_heartbeat(msg)
            elif t == "LOCAL_POSITION_NED":
                self.pos_ned = (msg.x, msg.y, msg.z)
                self.vel_ned = (msg.vx, msg.vy, msg.vz)
                self._publish_state()
            elif t == "ATTITUDE":
                self.att = (msg.roll, msg.pitch, msg.yaw, msg.yawspeed)
            elif t == "COMMAND_ACK":
                self.acks[msg.command] = msg.result
                if msg.result != MAV_RESULT_ACCEPTED:
                    self.log.error("the autopilot refused command %d (MAV_RESULT %d)",
                                   msg.command, msg.result)

    def _on_heartbeat(self, msg) -> None:
        kind = core.autopilot_kind(msg.autopilot)
        if kind is None:  # a GCS, another companion: not our autopilot
            return
        self.last_heartbeat_rx = time.monotonic()
        if self.target is None:
            self.target = (msg.get_srcSystem(), msg.get_srcComponent())
            self.autopilot = self.autopilot or kind
            self.log.info("autopilot: %s, system %d component %d", self.autopilot, *self.target)
        self.armed = bool(msg.base_mode & core.MAV_MODE_FLAG_SAFETY_ARMED)
        self.ap_mode = core.mode_name(self.autopilot, msg.custom_mode)

    def _request_telemetry(self) -> None:
        period_us = int(1e6 / self.cfg.bridge.telemetry_hz)
        for msg_id, us in ((mavutil.mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, period_us),
                           (mavutil.mavlink.MAVLINK_MSG_ID_ATTITUDE, period_us),
                           (mavutil.mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 200_000),
                           (mavutil.mavlink.MAVLINK_MSG_ID_SYS_STATUS, 1_000_000)):
            self._command(mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, us)
        self.intervals_set = True

    def _command(self, cmd: int, *params: float) -> None:
        p = [*params, 0, 0, 0, 0, 0, 0, 0][:7]
        assert self.target is not None
        self.conn.mav.command_long_send(self.target[0], self.target[1], cmd, 0, *p)

    def _publish_state(self) -> None:
        if self.pos_ned is None or self.att is None:
            return
        self._state_seq += 1
        roll, pitch, yaw, yaw_rate = self.att
        self.state = core.vehicle_state(now_ns(), self._state_seq, self.pos_ned, self.vel_ned,
                                        roll, pitch, yaw, yaw_rate, self.armed, self.ap_mode)
        if self.home is None:
            self.home = self.state.position_enu_m[:2]
        self.state_out.put(self.state)

    def _setpoint(self, now: float) -> None:
        c = self.cfg.bridge
        cmd = self.command.get()
        age = (time.time_ns() - self.command.arrived_ns) / NS_PER_S if cmd else 0.0
        d = core.decide(c, cmd, age, self.state, self.home)
        if d.rejected or d.clamped:
            self.counters.add("rejected" if d.rejected else "clamped")
        if d.setpoint is None:
            if d.link == "lost" and not self.hold_requested and self.autopilot:
                self.hold_requested = True
                self._set_mode(core.hold_mode(self.autopilot))
            self.streaming_since = None
            self.set_link(d.link, d.reason)
            return
        self.hold_requested = False
        sp = d.setpoint
        self.conn.mav.set_position_target_local_ned_send(
            int(now * 1000) & 0xFFFFFFFF, self.target[0], self.target[1],  # type: ignore
            mavutil.mavlink.MAV_FRAME_LOCAL_NED, sp.type_mask, 0, 0, 0, sp.vx_ned, sp.vy_ned,
            sp.vz_ned, 0, 0, 0, sp.yaw_ned, 0)
        self.counters.add("published")
        self.streaming_since = self.streaming_since or now
        self.set_link(d.link, d.reason)
        self._mode_and_arming(now)

    def _set_mode(self, mode: str) -> None:
        self.log.info("asking the autopilot for %s", mode)
        self._command(mavutil.mavlink.MAV_CMD_DO_SET_MODE,
                      *core.set_mode_params(self.autopilot, mode))

    def _mode_and_arming(self, now: float) -> None:
        c = self.cfg.bridge
        want = core.flight_mode(self.autopilot)
        if self.landing:
            return
        if self.ap_mode != want and now - self.last_mode_request > MODE_RETRY_S and (
                self.autopilot != "px4" or now - (self.streaming_since or now) > OFFBOARD_AFTER_S):
            self.last_mode_request = now
            self._set_mode(want)
        if c.arm and not self.armed and self.ap_mode == want and \
                now - self.last_mode_request > 0.5:
            self.log.info("arming")
            self._command(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            self.last_mode_request = now
        if c.arm and self.armed and not self.takeoff_done and self.autopilot == "ardupilot":
            self.log.info("taking off to %.1f m", c.takeoff_m)
            self._command(mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, c.takeoff_m)
            self.takeoff_done = True
        d = self.decision.get()
        if c.land_on_arrival and d is not None and d.mode == "arrived" and not self.landing:
            self.landing = True
            self.log.info("arrived: asking the autopilot to land")
            self._command(mavutil.mavlink.MAV_CMD_NAV_LAND)

    def _obstacle_distance(self) -> None:
        scan = self.scan.get()
        if scan is None:
            return
        dist, lo, hi = core.obstacle_distances(scan)
        self.conn.mav.obstacle_distance_send(
            int(time.time() * 1e6), mavutil.mavlink.MAV_DISTANCE_SENSOR_LASER, dist,
            core.OBSTACLE_INCREMENT_DEG, lo, hi, float(core.OBSTACLE_INCREMENT_DEG), 0.0,
            mavutil.mavlink.MAV_FRAME_BODY_FRD)

    # ------------------------------------------------------------ replay

    def _replay_tick(self) -> None:
        """A recorded log as the link: publish its state, send nothing."""
        if not hasattr(self, "_replay_t0"):  # a replay is over in moments: wait for a reader
            end = time.monotonic() + REPLAY_WAIT_S
            while not self.state_out.has_subscribers and time.monotonic() < end:
                self.shutdown.wait(0.05)
        msg = self.conn.recv_match(type=["HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE"],
                                   blocking=False)
        if msg is None:
            self.set_link("replay", "end of the log")
            self.shutdown.set()
            return
        self.set_link("replay", f"replaying {self.cfg.bridge.connection}")
        stamp = getattr(msg, "_timestamp", None)
        rate = self.cfg.bridge.replay_rate
        if not hasattr(self, "_replay_t0"):
            self._replay_t0 = (stamp or 0.0, time.monotonic())
        if rate > 0 and stamp is not None:
            due = self._replay_t0[1] + (stamp - self._replay_t0[0]) / rate
            self.shutdown.wait(max(0.0, due - time.monotonic()))
        t = msg.get_type()
        if t == "HEARTBEAT":
            kind = core.autopilot_kind(msg.autopilot)
            if kind:
                self.autopilot = self.autopilot or kind
                self.armed = bool(msg.base_mode & core.MAV_MODE_FLAG_SAFETY_ARMED)
                self.ap_mode = core.mode_name(self.autopilot, msg.custom_mode)
        elif t == "ATTITUDE":
            self.att = (msg.roll, msg.pitch, msg.yaw, msg.yawspeed)
        else:
            self.pos_ned = (msg.x, msg.y, msg.z)
            self.vel_ned = (msg.vx, msg.vy, msg.vz)
            self._publish_state()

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
