"""The bridge's link logic, pure: what the autopilot said in, what to send and publish out.

:class:`LinkCore` keeps the companion's side of the MAVLink conversation with PX4 or
ArduPilot (docs/mavlink-facts.md): find the autopilot by its heartbeat, ask for
telemetry, stream setpoints within the envelope (:func:`core.decide`), enter
OFFBOARD/GUIDED once the stream runs (PX4 wants more than a second of it), arm and take
off when asked, ask for a hold when the planner is lost, land on arrival, and drop the
autopilot when its heartbeat stops. Time comes in with every call (monotonic seconds;
the state's stamp in ns); what to do goes out as :data:`Action` values, which the shell
(service.py) encodes with pymavlink or publishes. No I/O here.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from foam_common.config import BridgeConfig
from foam_common.messages import LidarScan, PlannerDecision, VehicleState, VelocityCommand
from services.mavlink_bridge import core

HEARTBEAT_PERIOD_S = 1.0
LINK_LOST_S = 5.0  # about 5 missed autopilot heartbeats
OFFBOARD_AFTER_S = 1.2  # PX4 wants setpoints streaming for more than a second first
MODE_RETRY_S = 2.0
OBSTACLE_PERIOD_S = 0.1
TIMESYNC_PERIOD_S = 1.0
ROUND_TRIPS_KEPT = 5  # the speed clamp takes the worst of these
MAV_RESULT_ACCEPTED = 0

# MAV_CMD and message ids of common.xml (tests compare them with pymavlink's)
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MSG_SYS_STATUS, MSG_ATTITUDE, MSG_LOCAL_POSITION_NED, MSG_GLOBAL_POSITION_INT = 1, 30, 32, 33


@dataclass(frozen=True)
class SendHeartbeat:
    """The companion's own heartbeat (MAV_TYPE_ONBOARD_CONTROLLER)."""


@dataclass(frozen=True)
class SendCommand:
    """COMMAND_LONG to the autopilot; ``params`` 1-7."""

    command: int
    params: tuple[float, ...]


@dataclass(frozen=True)
class SendTimesync:
    """TIMESYNC with tc1 = 0: the autopilot answers with our ``ts1``, timing the link."""

    ts1: int


@dataclass(frozen=True)
class SendSetpoint:
    """SET_POSITION_TARGET_LOCAL_NED."""

    setpoint: core.LocalNedSetpoint
    time_boot_ms: int
    command_stamp_ns: int | None = None  # the planner command it carries (None: our hold)


@dataclass(frozen=True)
class SendObstacleDistance:
    distances_cm: list[int]
    min_cm: int
    max_cm: int


@dataclass(frozen=True)
class PublishState:
    state: VehicleState


@dataclass(frozen=True)
class LinkChanged:
    link: str
    reason: str
    autopilot: str
    mode: str
    armed: bool


@dataclass(frozen=True)
class Log:
    level: int
    text: str


@dataclass(frozen=True)
class Count:
    counter: str


Action = (SendHeartbeat | SendCommand | SendTimesync | SendSetpoint | SendObstacleDistance
          | PublishState | LinkChanged | Log | Count)


class LinkCore:
    """One MAVLink link's state; :meth:`reset` forgets the autopilot (a link lost)."""

    def __init__(self, cfg: BridgeConfig) -> None:
        self.cfg = cfg
        self.link = "connecting"
        self.reset()

    def reset(self) -> None:
        c = self.cfg
        self.target: tuple[int, int] | None = None
        self.autopilot = c.autopilot if c.autopilot != "auto" else ""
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
        self.pos_ned: tuple[float, float, float] | None = None
        self.vel_ned: tuple[float, float, float] | None = None
        self.att: tuple[float, float, float, float] | None = None
        self.home: tuple[float, float] | None = None
        self.state: VehicleState | None = None
        self.acks: dict[int, int] = {}
        self._state_seq = 0
        self.last_timesync_tx = 0.0
        self.round_trips_s: list[float] = []

    def set_link(self, link: str, reason: str) -> list[Action]:
        """The link's state, published on each change only."""
        if link == self.link:
            return []
        self.link = link
        return [LinkChanged(link, reason, self.autopilot or "?", self.ap_mode, self.armed)]

    # ------------------------------------------------------------ what the autopilot says

    def on_heartbeat(self, now_s: float, autopilot: int, system: int, component: int,
                     base_mode: int, custom_mode: int) -> list[Action]:
        kind = core.autopilot_kind(autopilot)
        if kind is None:  # a GCS, another companion: not our autopilot
            return []
        out: list[Action] = []
        self.last_heartbeat_rx = now_s
        if self.target is None:
            self.target = (system, component)
            self.autopilot = self.autopilot or kind
            out.append(Log(logging.INFO, f"autopilot: {self.autopilot}, system {system} "
                                         f"component {component}"))
        self.armed = bool(base_mode & core.MAV_MODE_FLAG_SAFETY_ARMED)
        self.ap_mode = core.mode_name(self.autopilot, custom_mode)
        return out

    def on_attitude(self, roll: float, pitch: float, yaw: float, yaw_rate: float) -> None:
        self.att = (roll, pitch, yaw, yaw_rate)

    def on_local_position(self, stamp_ns: int, pos_ned: tuple[float, float, float],
                          vel_ned: tuple[float, float, float]) -> list[Action]:
        """A position: the vehicle state, once an attitude has come too."""
        self.pos_ned, self.vel_ned = pos_ned, vel_ned
        if self.att is None:
            return []
        self._state_seq += 1
        roll, pitch, yaw, yaw_rate = self.att
        self.state = core.vehicle_state(stamp_ns, self._state_seq, pos_ned, vel_ned, roll,
                                        pitch, yaw, yaw_rate, self.armed, self.ap_mode)
        if self.home is None:
            self.home = self.state.position_enu_m[:2]
        return [PublishState(self.state)]

    def on_timesync(self, now_s: float, tc1: int, ts1: int) -> None:
        """An answer to our TIMESYNC (tc1 set, ts1 ours: sent at ts1 ns monotonic)."""
        if tc1 == 0 or ts1 <= 0:
            return  # a request (from a GCS), not an answer
        rtt = now_s - ts1 / 1e9
        if 0.0 <= rtt < 10.0:
            self.round_trips_s = [*self.round_trips_s, rtt][-ROUND_TRIPS_KEPT:]

    @property
    def round_trip_s(self) -> float | None:
        return max(self.round_trips_s) if self.round_trips_s else None

    def on_command_ack(self, command: int, result: int) -> list[Action]:
        self.acks[command] = result
        if result != MAV_RESULT_ACCEPTED:
            return [Log(logging.ERROR, f"the autopilot refused command {command} "
                                       f"(MAV_RESULT {result})")]
        return []

    # ------------------------------------------------------------ the loop

    def tick(self, now_s: float, command: VelocityCommand | None, command_age_s: float,
             fresh: bool, decision: PlannerDecision | None, scan: LidarScan | None
             ) -> list[Action]:
        """One turn: the heartbeat, telemetry requests, the setpoint (a ``fresh`` command
        at once, else at ``setpoint_hz``), mode and arming, OBSTACLE_DISTANCE."""
        c = self.cfg
        out: list[Action] = []
        if now_s - self.last_heartbeat_tx >= HEARTBEAT_PERIOD_S:  # from the setpoint loop
            self.last_heartbeat_tx = now_s
            out.append(SendHeartbeat())
        if self.target is None:
            return out
        if now_s - self.last_heartbeat_rx > LINK_LOST_S:
            out += self.set_link("waiting", "autopilot heartbeat lost")
            self.reset()
            return out
        if not self.intervals_set:
            out += self._request_telemetry()
        if now_s - self.last_timesync_tx >= TIMESYNC_PERIOD_S:
            self.last_timesync_tx = now_s
            out.append(SendTimesync(int(now_s * 1e9)))
        if fresh or now_s - self.last_setpoint_tx >= 1.0 / c.setpoint_hz:
            self.last_setpoint_tx = now_s
            out += self._setpoint(now_s, command, command_age_s, decision)
        if c.obstacle_distance and now_s - self.last_obstacle_tx >= OBSTACLE_PERIOD_S:
            self.last_obstacle_tx = now_s
            if scan is not None:
                out.append(SendObstacleDistance(*core.obstacle_distances(scan)))
        return out

    def _request_telemetry(self) -> list[Action]:
        period_us = int(1e6 / self.cfg.telemetry_hz)
        self.intervals_set = True
        return [self._command(MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, us)
                for msg_id, us in ((MSG_LOCAL_POSITION_NED, period_us),
                                   (MSG_ATTITUDE, period_us), (MSG_GLOBAL_POSITION_INT, 200_000),
                                   (MSG_SYS_STATUS, 1_000_000))]

    @staticmethod
    def _command(cmd: int, *params: float) -> SendCommand:
        return SendCommand(cmd, tuple([*params, 0, 0, 0, 0, 0, 0, 0][:7]))

    def _set_mode(self, mode: str) -> list[Action]:
        return [Log(logging.INFO, f"asking the autopilot for {mode}"),
                self._command(MAV_CMD_DO_SET_MODE, *core.set_mode_params(self.autopilot, mode))]

    def _setpoint(self, now_s: float, command: VelocityCommand | None, age_s: float,
                  decision: PlannerDecision | None) -> list[Action]:
        d = core.decide(self.cfg, command, age_s, self.state, self.home, self.round_trip_s)
        out: list[Action] = []
        if d.rejected or d.clamped:
            out.append(Count("rejected" if d.rejected else "clamped"))
        if d.setpoint is None:
            if d.link == "lost" and not self.hold_requested and self.autopilot:
                self.hold_requested = True
                out += self._set_mode(core.hold_mode(self.autopilot))
            self.streaming_since = None
            return out + self.set_link(d.link, d.reason)
        self.hold_requested = False
        carried = command.stamp_ns if command is not None and d.link == "streaming" else None
        out += [SendSetpoint(d.setpoint, int(now_s * 1000) & 0xFFFFFFFF, carried),
                Count("published")]
        self.streaming_since = self.streaming_since or now_s
        out += self.set_link(d.link, d.reason)
        return out + self._mode_and_arming(now_s, decision)

    def _mode_and_arming(self, now_s: float, decision: PlannerDecision | None) -> list[Action]:
        c = self.cfg
        want = core.flight_mode(self.autopilot)
        if self.landing:
            return []
        out: list[Action] = []
        if self.ap_mode != want and now_s - self.last_mode_request > MODE_RETRY_S and (
                self.autopilot != "px4" or
                now_s - (self.streaming_since or now_s) > OFFBOARD_AFTER_S):
            self.last_mode_request = now_s
            out += self._set_mode(want)
        if c.arm and not self.armed and self.ap_mode == want and \
                now_s - self.last_mode_request > 0.5:
            out += [Log(logging.INFO, "arming"), self._command(MAV_CMD_COMPONENT_ARM_DISARM, 1)]
            self.last_mode_request = now_s
        if c.arm and self.armed and not self.takeoff_done and self.autopilot == "ardupilot":
            out += [Log(logging.INFO, f"taking off to {c.takeoff_m:.1f} m"),
                    self._command(MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, c.takeoff_m)]
            self.takeoff_done = True
        if c.land_on_arrival and decision is not None and decision.mode == "arrived":
            self.landing = True
            out += [Log(logging.INFO, "arrived: asking the autopilot to land"),
                    self._command(MAV_CMD_NAV_LAND)]
        return out
