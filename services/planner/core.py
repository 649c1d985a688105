"""Fusion and local planning: two occupancies + state + goal in, a command out.

One decision per call of :meth:`PlannerCore.step`, in the mode ``planner.mode`` names:

- ``paper``: eq. 3 and minYawCost (``services/planner/paper.py``);
- ``foam``: the speed-keeping dynamic window over the remembered scans and the metric
  camera's obstacles (``services/planner/window.py``), eq. 3's fused occupancy as a cost;
- ``px4-cp``, ``ardupilot-bendyruler``, ``vfh-plus``: the autopilots' avoidance and
  VFH+ as baselines (``services/planner/baselines.py``), fed the same scan;
- ``straight``: no avoidance at all, the floor of every comparison;
- ``oracle``: the sim's world instead of the sensors, the fastest way the airframe can
  fly (``services/planner/oracle.py``): the limit every other planner is measured against.

Below half the mission altitude (after a takeoff) every mode climbs on the spot first.

Watchdogs, in every mode because they are safety, not algorithm: a stale camera flies
lidar-only with a lower speed cap, a stale lidar camera-only with a lower cap still; a
stale state or both sensors stale command one stop, then nothing, so that the bridge's
and the autopilot's failsafes take over.

Time is passed in: ``now_ns`` is in the clock of the stamps (sim time in lockstep).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from foam_common.config import BASELINE_MODES, PlannerConfig
from foam_common.messages import (
    Goal,
    PlannerDecision,
    SectorOccupancy,
    VehicleState,
    VelocityCommand,
    WorldGeometry,
)
from foam_common.runtime import FUTURE_TOLERANCE_S, NS_PER_S, is_stale
from foam_common.sectors import median_index, sector_of_bearing, wrap_angle
from services.planner.baselines import Baseline
from services.planner.fusion import fuse, usable
from services.planner.oracle import Oracle
from services.planner.paper import paper_choice
from services.planner.window import DynamicWindow

CRUISE_WITHIN_RAD = math.radians(10.0)  # a course this close to the desired one is "cruise"
CLIMB_FIRST_FRACTION = 0.5  # below this share of the mission altitude: climb, do not travel
SETTLE_S = 1.0  # within the acceptance radius, the goal is closed at its distance per second


@dataclass(frozen=True)
class PlanOutput:
    command: VelocityCommand | None
    decision: PlannerDecision


def motion_mode(speed_m_s: float, course_rad: float, desired_rad: float) -> str:
    """The decision's mode for planners that choose a course: stopped, on the desired
    course (within 10 deg), or avoiding."""
    if speed_m_s < 0.05:
        return "stop"
    return "cruise" if abs(wrap_angle(course_rad - desired_rad)) < CRUISE_WITHIN_RAD else "avoid"


def carrot_enu(pos: np.ndarray, start: np.ndarray, goal: np.ndarray, lookahead_m: float
               ) -> np.ndarray:
    """A point ``lookahead_m`` ahead of the vehicle's projection on the start-goal line."""
    line = goal - start
    length = float(np.hypot(*line))
    if length < 1e-6:
        return goal
    u = line / length
    s = float(np.clip(np.dot(pos - start, u), 0.0, length))
    if np.hypot(*(goal - pos)) <= lookahead_m:
        return goal
    return start + u * min(length, s + lookahead_m)


class PlannerCore:
    def __init__(self, cfg: PlannerConfig, sectors: int, hfov_rad: float) -> None:
        self.cfg = cfg
        self.m = sectors
        self.hfov = hfov_rad
        self.window = DynamicWindow(cfg, sectors, hfov_rad)
        self.goal: Goal | None = None
        self._start = np.zeros(2)
        self._seq = 0
        self._failsafe_sent = False
        self._baseline = self._new_baseline()
        self.world: WorldGeometry | None = None
        self._oracle: Oracle | None = None
        self._newest_state_ns: int | None = None
        self.clock_steps_back = 0

    # ------------------------------------------------------------ mission

    def set_goal(self, goal: Goal, state: VehicleState | None) -> None:
        self.goal = goal
        if goal.start_enu_m is not None:
            self._start = np.array(goal.start_enu_m[:2])
        elif state is not None:
            self._start = np.array(state.position_enu_m[:2])
        else:
            self._start = np.array(goal.position_enu_m[:2])
        self._failsafe_sent = False
        self._forget_memory()

    def note_traffic(self, vid: str, state: VehicleState, right_of_way: bool) -> None:
        """Another vehicle's state (``planner.traffic``): foam flies around it, always if
        it has the ``right_of_way`` over this vehicle, else while it hovers or has not
        given way."""
        if self.cfg.traffic and self.cfg.mode == "foam":
            self.window.note_traffic(vid, state, right_of_way)

    def set_world(self, world: WorldGeometry) -> None:
        """The sim's world, which only the oracle reads."""
        self.world = world
        self._oracle = None

    def _forget_memory(self) -> None:
        """What the planner remembers between decisions: the dynamic window's poses,
        scans, escape and last course, the baselines' state."""
        self.window.reset()
        self._baseline = self._new_baseline()
        self._oracle = None

    def _new_baseline(self) -> Baseline | None:
        if self.cfg.mode not in BASELINE_MODES:
            return None
        return Baseline(self.cfg.mode, self.cfg.baseline_params)

    # ------------------------------------------------------------ one decision

    def step(self, now_ns: int, state: VehicleState | None, camera: SectorOccupancy | None,
             lidar: SectorOccupancy | None) -> PlanOutput:
        cfg = self.cfg
        self._seq += 1
        if self.goal is None:
            return self._output(now_ns, None, "idle", "none", "no goal", now_ns)
        if state is not None:
            if self._newest_state_ns is not None and \
                    state.stamp_ns < self._newest_state_ns - FUTURE_TOLERANCE_S * NS_PER_S:
                # the wall clock stepped back (NTP): every remembered stamp is now in the
                # future of each new one and would outlive it (the memory pruned the new
                # scans as the oldest, its field froze: a collision in
                # benchmarks/reliability.py faults). Forget; the sensors refill it in a scan.
                self.clock_steps_back += 1
                self._forget_memory()
            self._newest_state_ns = state.stamp_ns
        if state is None or is_stale(state.stamp_ns, now_ns, cfg.state_timeout_s):
            return self._failsafe(now_ns, "vehicle state stale")
        camera = usable(camera, now_ns, cfg.camera_timeout_s, cfg.w_camera, self.m, self.hfov)
        lidar = usable(lidar, now_ns, cfg.lidar_timeout_s, cfg.w_lidar, self.m, self.hfov)
        sensorless = cfg.mode in ("straight", "oracle")
        if camera is None and lidar is None and not sensorless:  # the blind floor
            return self._failsafe(now_ns, "camera and lidar stale")
        self._failsafe_sent = False
        source_ns = min(x.stamp_ns for x in (camera, lidar, state) if x is not None)
        self.window.note_state(state)

        goal = self.goal
        pos = np.array(state.position_enu_m[:2])
        goal_xy = np.array(goal.position_enu_m[:2])
        dist = float(np.hypot(*(goal_xy - pos)))
        altitude = goal.position_enu_m[2]
        cruise = goal.speed_m_s if goal.speed_m_s > 0 else cfg.speed_m_s
        yaw = state.yaw_rad
        if sensorless:
            p, blind, sensors = np.zeros(self.m), np.zeros(self.m, bool), "none"
        else:  # the paper fuses eq. 3 as written; foam sets aside what the camera cannot judge
            p, blind, sensors = fuse(camera, lidar, cfg.w_camera, cfg.w_lidar,
                                     cfg.unknown_as_occupied and cfg.mode != "paper")
        to_goal = math.atan2(*(goal_xy - pos)[::-1])
        if dist <= goal.acceptance_radius_m:
            # settle on the goal itself, not where the circle was met: held at its edge, a
            # vehicle whose estimate is off by half a metre is truly outside it for good
            cmd = self._command(now_ns, source_ns, min(dist / SETTLE_S, cruise), to_goal, yaw,
                                altitude)
            return self._output(now_ns, cmd, "arrived", sensors, "within acceptance radius",
                                source_ns, dist=dist)
        goal_bearing = wrap_angle(to_goal - yaw)
        if state.position_enu_m[2] < CLIMB_FIRST_FRACTION * altitude:
            # just taken off (or sagging badly): near the ground the lidar sees the ground
            # and the camera the grass; climb on the spot before going anywhere
            cmd = self._command(now_ns, source_ns, 0.0, yaw, yaw, altitude)
            return self._output(now_ns, cmd, "climb", sensors, "below half the altitude",
                                source_ns, dist=dist)
        if cfg.mode == "straight":
            cmd = self._command(now_ns, source_ns, cruise, yaw + goal_bearing,
                                yaw + goal_bearing, altitude)
            return self._output(now_ns, cmd, "cruise", "none", "straight to the goal",
                                source_ns, cap=cruise, dist=dist)
        if cfg.mode == "oracle":
            return self._plan_oracle(now_ns, source_ns, pos, yaw,
                                     float(np.hypot(*state.velocity_enu_m_s[:2])), goal_xy,
                                     altitude, cruise, dist)
        cap = cruise
        if sensors == "lidar-only" and cfg.w_camera > 0:
            cap = min(cap, cfg.lidar_only_speed_m_s)
        elif sensors == "camera-only" and cfg.w_lidar > 0:
            cap = min(cap, cfg.camera_only_speed_m_s)

        if cfg.mode == "paper":
            chosen, yaw_cmd = paper_choice(cfg, p, yaw, goal_bearing, self.hfov)
            med = median_index(self.m)
            mode = "cruise" if chosen == med else "avoid"
            cmd = self._command(now_ns, source_ns, cap, yaw_cmd, yaw_cmd, altitude)
            return self._output(now_ns, cmd, mode, sensors, "paper minYawCost", source_ns,
                                p=p, chosen=chosen, desired=med, cap=cap, dist=dist)
        if self._baseline is not None:
            return self._plan_baseline(now_ns, source_ns, state, p, sensors, lidar, cap,
                                       altitude, goal_xy, goal_bearing, dist)
        profiles = [x for x in (lidar, camera) if x is not None and x.polar_range_m is not None]
        if not profiles:  # eq. 1 alone ranges nothing: nothing is known to be free
            cmd = self._command(now_ns, source_ns, 0.0, yaw, yaw, altitude)
            return self._output(now_ns, cmd, "stop", sensors, "no range profile: holding",
                                source_ns, p=p, blocked=blind, dist=dist)
        return self._plan_foam(now_ns, source_ns, state, p, blind, sensors, profiles, cap,
                               cruise, altitude, pos, goal_xy, goal_bearing, dist)

    def _plan_baseline(self, now_ns: int, source_ns: int, state: VehicleState, p: np.ndarray,
                       sensors: str, lidar: SectorOccupancy | None, cap: float,
                       altitude: float, goal_xy: np.ndarray, goal_bearing: float,
                       dist: float) -> PlanOutput:
        """A baseline (services/planner/baselines.py), fed the same scan; each handles a
        missing or stale scan as its firmware does."""
        assert self._baseline is not None
        yaw = state.yaw_rad
        c = self._baseline.step(now_ns, state, lidar, goal_xy, cap)
        rel = wrap_angle(c.course_rad - yaw)
        mode = motion_mode(c.speed_m_s, c.course_rad, yaw + goal_bearing)
        cmd = self._command(now_ns, source_ns, min(c.speed_m_s, cap), c.course_rad, c.yaw_rad,
                            altitude)
        return self._output(now_ns, cmd, mode, sensors, c.reason, source_ns, p=p,
                            chosen=int(sector_of_bearing(rel, self.m, self.hfov)),
                            cap=c.speed_m_s, dist=dist)

    def _plan_oracle(self, now_ns: int, source_ns: int, pos: np.ndarray, yaw: float,
                     speed_now: float, goal_xy: np.ndarray, altitude: float, cruise: float,
                     dist: float) -> PlanOutput:
        if self._oracle is None and self.world is not None:
            self._oracle = Oracle(self.cfg)
            if self._oracle.plan(self.world, pos, goal_xy, altitude, cruise) is None:
                self._oracle = None
                self.world = None  # no way: hold, and do not search again each decision
        if self._oracle is None:
            cmd = self._command(now_ns, source_ns, 0.0, yaw, yaw, altitude)
            return self._output(now_ns, cmd, "stop", "none", "oracle: no world, or no way",
                                source_ns, dist=dist)
        v = self._oracle.velocity(pos, speed_now)
        speed = float(np.hypot(*v))
        course = math.atan2(v[1], v[0]) if speed > 1e-6 else yaw
        cmd = self._command(now_ns, source_ns, speed, course, course, altitude)
        return self._output(now_ns, cmd, motion_mode(speed, course, course), "none",
                            "oracle: the known world's fastest way", source_ns, cap=speed,
                            dist=dist)

    def _plan_foam(self, now_ns: int, source_ns: int, state: VehicleState, p: np.ndarray,
                   blind: np.ndarray, sensors: str, profiles: list[SectorOccupancy], cap: float,
                   cruise: float, altitude: float, pos: np.ndarray, goal_xy: np.ndarray,
                   goal_bearing: float, dist: float) -> PlanOutput:
        yaw = state.yaw_rad
        if self.cfg.goal_directed:
            desired = yaw + goal_bearing
        else:  # back to the start-goal line
            carrot = carrot_enu(pos, self._start, goal_xy, self.cfg.carrot_m)
            desired = math.atan2(carrot[1] - pos[1], carrot[0] - pos[0])
        c = self.window.plan(now_ns, state, profiles, p, blind, cruise, cap, desired, goal_xy,
                             dist)
        rel = wrap_angle(c.course_rad - yaw)
        chosen = int(sector_of_bearing(rel, self.m, self.hfov))
        half = self.hfov / 2
        desired_sector = int(sector_of_bearing(
            np.clip(wrap_angle(desired - yaw), -half, half), self.m, self.hfov))
        mode = "avoid" if c.escaping and c.speed_m_s > 0 else \
            motion_mode(c.speed_m_s, c.course_rad, desired)
        cmd = self._command(now_ns, source_ns, c.speed_m_s, c.course_rad, c.yaw_rad, altitude)
        return self._output(now_ns, cmd, mode, sensors, c.reason, source_ns, p=p,
                            blocked=blind, chosen=chosen, desired=desired_sector,
                            cap=c.speed_m_s, dist=dist)

    # ------------------------------------------------------------ helpers

    def _failsafe(self, now_ns: int, reason: str) -> PlanOutput:
        cmd = None
        if not self._failsafe_sent:  # one stop command, then silence
            self._failsafe_sent = True
            assert self.goal is not None  # no goal, no flight: idle before any failsafe
            cmd = self._command(now_ns, now_ns, 0.0, 0.0, 0.0, self.goal.position_enu_m[2],
                                hold=True)
        return self._output(now_ns, cmd, "failsafe", "none", reason, now_ns)

    def _command(self, now_ns: int, source_ns: int, speed: float, course: float, yaw: float,
                 altitude: float, hold: bool = False) -> VelocityCommand:
        return VelocityCommand(stamp_ns=now_ns, seq=self._seq, source_stamp_ns=source_ns,
                               speed_m_s=float(max(speed, 0.0)), course_rad=wrap_angle(course),
                               yaw_rad=wrap_angle(yaw), altitude_m=float(altitude), hold=hold)

    def _output(self, now_ns: int, cmd: VelocityCommand | None, mode: str, sensors: str,
                reason: str, source_ns: int, *, p: np.ndarray | None = None,
                blocked: np.ndarray | None = None, chosen: int = -1, desired: int = -1,
                cap: float = 0.0, dist: float = math.inf) -> PlanOutput:
        m = self.m
        p = np.zeros(m) if p is None else p
        blocked = np.zeros(m, bool) if blocked is None else blocked
        decision = PlannerDecision(
            stamp_ns=now_ns, seq=self._seq, source_stamp_ns=source_ns,
            fused_occupancy=tuple(float(x) for x in np.clip(p, 0.0, 2.0)),
            blocked=tuple(bool(b) for b in blocked), chosen_sector=chosen,
            desired_sector=desired, mode=mode, sensors=sensors,
            speed_cap_m_s=float(min(max(cap, 0.0), 50.0)), distance_to_goal_m=dist,
            reason=reason[:200], commanded=cmd is not None)
        return PlanOutput(cmd, decision)
