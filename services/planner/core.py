"""Fusion and local planning: two occupancies + state + goal in, a command out.

Paper mode (``planner.mode = "paper"``), as read in docs/algorithm.md:

- eq. 3: ``P_i = w_C P_i^C + w_L P_i^L`` with ``w_C + w_L = 1``;
- minYawCost: among the sectors of minimum ``P``, the one nearest the median sector
  (a tie between equally near sectors goes to the left one, the first the loop meets);
- yaw: a chosen sector ``s`` right of the median turns right by 10 deg per sector of
  offset, left of it turns left (ENU yaw grows to the left, so
  ``yaw = yaw_now - 10 deg * (s - median)``: the chosen sector's centre comes straight
  ahead); the median keeps ``yaw <- currYaw`` (``paper-literal``), or, with
  ``paper_goal_seeking`` (``paper``), turns towards the goal only as far as the field of
  view and the sectors as free as the median allow (:func:`paper_goal_turn_rad`);
- constant speed and altitude; the velocity points along the commanded yaw.

Foam mode (``planner.mode = "foam"``) is the speed-keeping planner of
``services/planner/fast.py``; ``px4-cp`` and ``ardupilot-bendyruler`` are the autopilots'
avoidance of ``services/planner/baselines.py``. Sector mode (``"sector"``, the earlier foam
planner) adds to the paper, each a switch (``auto`` = on in every mode but paper):

- ``goal_directed``: the desired sector holds a carrot on the start-goal line (not
  simply the median), so the vehicle returns to the line after each avoidance;
- ``clearance``: a sector whose corridor (the vehicle's radius plus a margin, from the
  lidar's ``free_distance_m`` over the full 360 deg scan) is shorter than the
  stopping distance is blocked, whatever eq. 3 says;
- ``speed_scaling``: fly no faster than lets the vehicle stop within the free
  distance of the chosen sector, given a reaction time and a braking deceleration;
- ``hysteresis``: keep the current sector unless another is better by a margin;
- ``unknown_as_occupied``: a camera sector the camera could not judge takes the
  lidar's value alone (weights renormalised per sector), and blocks when the lidar
  is lost too;
- ``stop_when_blocked``: nothing free means stop and turn towards the freer side;
- ``escape``: when progress to the goal stalls, follow the freer side (a bug-like
  detour) until the vehicle is clearly closer to the goal than where it got stuck.

Below half the mission altitude (after a takeoff) every mode climbs on the spot first.

Watchdogs, in every mode because they are safety, not algorithm: a stale camera
flies lidar-only with a lower speed cap, a stale lidar camera-only with a lower cap
still; a stale state or both sensors stale command one stop, then nothing, so that
the bridge's and the autopilot's failsafes take over.

Time is passed in: ``now_ns`` is in the clock of the stamps (sim time in lockstep).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

import services.planner.baselines as baselines
from foam_common.config import PlannerConfig, resolve_switch
from foam_common.messages import (
    Goal,
    PlannerDecision,
    SectorOccupancy,
    VehicleState,
    VelocityCommand,
)
from foam_common.runtime import FUTURE_TOLERANCE_S, NS_PER_S, is_stale
from foam_common.sectors import centre_bearings_rad, median_index, sector_of_bearing, wrap_angle
from services.planner.fast import FastPlanner

EQUAL_OCCUPANCY = 1e-9  # minYawCost's "P = P_min", with room for float rounding
K_GOAL = 0.6  # cost of the full field of view of deviation from the desired bearing
K_SPEED = 1.0  # cost of a sector that allows no speed at all
K_OPEN = 0.3  # cost of a short corridor even when it allows the full speed ...
OPEN_SCALE_M = 6.0  # ... decaying with the free distance on this scale
BRAKE_BUFFER_M = 0.5  # kept free beyond the computed stopping point
BLOCKED_FREE_M = 1.2  # a corridor shorter than this is blocked at any speed
STOP_TURN_RAD = math.radians(45.0)  # turn-in-place step when nothing is free
STALL_WINDOW_S = 4.0  # escape: no progress for this long means stuck
STALL_PROGRESS_M = 1.0
ESCAPE_MAX_S = 12.0
ESCAPE_EXIT_GAIN_M = 1.0
TURN_SLOWDOWN_MIN = 0.5  # speed factor at a 90 deg heading change
FACE_GOAL_SPEED_M_S = 1.5  # the goal beyond the field of view: turn to it at this speed
CREEP_AFTER_S = 2.0  # everything blocked this long: creep out ...
CREEP_SPEED_M_S = 0.5  # ... at this speed ...
CREEP_MIN_FREE_M = 0.6  # ... along the longest corridor if it is at least this long
CRUISE_WITHIN_RAD = math.radians(10.0)  # a course this close to the desired one is "cruise"
CLIMB_FIRST_FRACTION = 0.5  # below this share of the mission altitude: climb, do not travel


@dataclass(frozen=True)
class PlanOutput:
    command: VelocityCommand | None
    decision: PlannerDecision


def min_yaw_cost(p: np.ndarray, tie_tolerance: float = 0.0) -> int:
    """The paper's minYawCost: the minimum-occupancy sector nearest the median.

    Sectors within ``tie_tolerance`` of the minimum count as minimal (see
    docs/algorithm.md: with a camera in the loop no two values are ever equal).
    """
    med = median_index(len(p))
    candidates = np.flatnonzero(p <= p.min() + max(tie_tolerance, EQUAL_OCCUPANCY))
    return int(min(candidates, key=lambda h: (abs(h - med), h)))


def paper_yaw_rad(yaw_now_rad: float, chosen: int, m: int, step_rad: float) -> float:
    """Yaw after the paper's step: right of the median turns right (ENU: negative)."""
    return yaw_now_rad - step_rad * (chosen - median_index(m))


def paper_goal_turn_rad(p: np.ndarray, goal_bearing_rad: float, tie_tolerance: float,
                        hfov_rad: float) -> float:
    """The least goal-seeking a "local planner towards a given target" needs, for when
    minYawCost keeps the median: turn towards the goal, but never past the field of view
    and never further than the centre of the last sector, counted from the median towards
    the goal, that is still as free as the median (within the tie tolerance). A goal
    inside the median sector is turned to directly; with the neighbour towards the goal
    occupied, the turn stays inside the median sector (half a sector)."""
    m = len(p)
    med, w = median_index(m), hfov_rad / m
    target = float(np.clip(goal_bearing_rad, -hfov_rad / 2, hfov_rad / 2))
    step = -1 if target > 0 else 1  # left (positive bearing) is the lower index
    limit = float(p.min()) + max(tie_tolerance, EQUAL_OCCUPANCY)
    k = med
    while 0 <= k + step < m and p[k + step] <= limit:
        k += step
    allowed = max(abs(float(centre_bearings_rad(m, hfov_rad)[k])), w / 2)
    return float(np.clip(target, -allowed, allowed))


def motion_mode(speed_m_s: float, course_rad: float, desired_rad: float) -> str:
    """The decision's mode for planners that choose a course: stopped, on the desired
    course (within 10 deg), or avoiding."""
    if speed_m_s < 0.05:
        return "stop"
    return "cruise" if abs(wrap_angle(course_rad - desired_rad)) < CRUISE_WITHIN_RAD else "avoid"


def stopping_speed_m_s(free_m: np.ndarray, decel_m_s2: float, reaction_s: float,
                       velocity_tau_s: float = 0.0) -> np.ndarray:
    """Highest speed from which the vehicle stops within ``free_m - buffer``.

    Two models of the braking, and the more cautious wins: a constant deceleration,
    ``v t_r + v^2 / (2 a) = d``, and the exponential decay of an autopilot's velocity
    P-loop with time constant ``tau`` (PX4: 1 / MPC_XY_VEL_P_ACC), ``v (t_r + tau) = d``.
    """
    d = np.maximum(np.asarray(free_m, dtype=np.float64) - BRAKE_BUFFER_M, 0.0)
    with np.errstate(invalid="ignore"):
        v = decel_m_s2 * (-reaction_s + np.sqrt(reaction_s**2 + 2 * d / decel_m_s2))
        if velocity_tau_s > 0:
            v = np.minimum(v, d / (reaction_s + velocity_tau_s))
    return np.where(np.isinf(d), np.inf, v)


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


def fuse(camera: SectorOccupancy | None, lidar: SectorOccupancy | None, w_camera: float,
         w_lidar: float, unknown_as_occupied: bool) -> tuple[np.ndarray, np.ndarray, str]:
    """Eq. 3, renormalising weights over the sensors present; (P, camera-blind, sensors).

    With ``unknown_as_occupied`` a camera-unknown sector takes the lidar's value alone,
    and is reported blind (blocking) when there is no lidar.
    """
    have_c = camera is not None and w_camera > 0
    have_l = lidar is not None and w_lidar > 0
    m = (camera or lidar).sectors  # type: ignore[union-attr]
    if not (have_c or have_l):
        return np.zeros(m), np.ones(m, bool), "none"
    wc = np.full(m, w_camera if have_c else 0.0)
    wl = np.full(m, w_lidar if have_l else 0.0)
    blind = np.zeros(m, bool)
    if have_c and unknown_as_occupied:
        unknown = np.asarray(camera.unknown, bool)  # type: ignore[union-attr]
        wc[unknown] = 0.0
        blind = unknown & (wl == 0)
    total = wc + wl
    total[total == 0] = 1.0
    pc = np.asarray(camera.occupancy) if have_c else np.zeros(m)  # type: ignore[union-attr]
    pl = np.asarray(lidar.occupancy) if have_l else np.zeros(m)  # type: ignore[union-attr]
    p = (wc * pc + wl * pl) / total
    sensors = "fused" if have_c and have_l else ("camera-only" if have_c else "lidar-only")
    return p, blind, sensors


class PlannerCore:
    def __init__(self, cfg: PlannerConfig, sectors: int, hfov_rad: float) -> None:
        self.cfg = cfg
        self.m = sectors
        self.hfov = hfov_rad
        mode = cfg.mode
        self.paper = mode == "paper"
        self.goal_directed = resolve_switch(cfg.goal_directed, mode)
        self.hysteresis = resolve_switch(cfg.hysteresis, mode)
        self.clearance = resolve_switch(cfg.clearance, mode)
        self.speed_scaling = resolve_switch(cfg.speed_scaling, mode)
        self.stop_when_blocked = resolve_switch(cfg.stop_when_blocked, mode)
        self.unknown_as_occupied = resolve_switch(cfg.unknown_as_occupied, mode)
        self.escape = resolve_switch(cfg.escape, mode)
        self.bearings = centre_bearings_rad(sectors, hfov_rad)
        self.fast = FastPlanner(cfg, sectors, hfov_rad,
                                lookahead=resolve_switch(cfg.lookahead, mode),
                                clearance=self.clearance, hysteresis=self.hysteresis,
                                speed_scaling=self.speed_scaling, escape=self.escape)
        self.goal: Goal | None = None
        self._start = np.zeros(2)
        self._seq = 0
        self._prev_course: float | None = None  # world course of the last choice
        self._blocked_since_ns: int | None = None
        self._stop_turn_rad = STOP_TURN_RAD
        self._failsafe_sent = False
        self._progress: list[tuple[int, float]] = []
        self._escape_side = 0  # +1 left, -1 right, 0 off
        self._escape_since_ns = 0
        self._escape_entry_dist = math.inf
        self._bendyruler = baselines.BendyRuler()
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

    def _forget_memory(self) -> None:
        """What the planner remembers between decisions: the last course, the progress and
        blocked timers, the fast planner's poses and scans."""
        self._prev_course = None
        self._progress.clear()
        self._escape_side = 0
        self._blocked_since_ns = None
        self.fast.reset()
        self._bendyruler = baselines.BendyRuler()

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
                # future of each new one and would outlive it (the fast planner pruned the
                # new scans as the oldest, its field froze: a collision in
                # benchmarks/reliability.py faults). Forget; the sensors refill it in a scan.
                self.clock_steps_back += 1
                self._forget_memory()
            self._newest_state_ns = state.stamp_ns
        if state is None or is_stale(state.stamp_ns, now_ns, cfg.state_timeout_s):
            return self._failsafe(now_ns, "vehicle state stale")
        camera = self._usable(camera, now_ns, cfg.camera_timeout_s, cfg.w_camera)
        lidar = self._usable(lidar, now_ns, cfg.lidar_timeout_s, cfg.w_lidar)
        if camera is None and lidar is None and cfg.mode != "straight":  # the blind floor
            return self._failsafe(now_ns, "camera and lidar stale")
        self._failsafe_sent = False
        source_ns = min(x.stamp_ns for x in (camera, lidar, state) if x is not None)
        self.fast.note_state(state)

        goal = self.goal
        pos = np.array(state.position_enu_m[:2])
        goal_xy = np.array(goal.position_enu_m[:2])
        dist = float(np.hypot(*(goal_xy - pos)))
        altitude = goal.position_enu_m[2]
        cruise = goal.speed_m_s if goal.speed_m_s > 0 else cfg.speed_m_s
        yaw = state.yaw_rad
        if cfg.mode == "straight":  # the floor of every comparison: no avoidance at all
            p, blind, sensors = np.zeros(self.m), np.zeros(self.m, bool), "none"
        else:
            p, blind, sensors = fuse(camera, lidar, cfg.w_camera, cfg.w_lidar,
                                     self.unknown_as_occupied)
        if dist <= goal.acceptance_radius_m:
            cmd = self._command(now_ns, source_ns, 0.0, yaw, yaw, altitude, hold=True)
            return self._output(now_ns, cmd, "arrived", sensors, "within acceptance radius",
                                source_ns, dist=dist)
        goal_bearing = wrap_angle(math.atan2(*(goal_xy - pos)[::-1]) - yaw)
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
        cap = cruise
        if sensors == "lidar-only" and cfg.w_camera > 0:
            cap = min(cap, cfg.lidar_only_speed_m_s)
        elif sensors == "camera-only" and cfg.w_lidar > 0:
            cap = min(cap, cfg.camera_only_speed_m_s)

        if self.paper:
            chosen = min_yaw_cost(p, cfg.paper_tie_tolerance)
            med = median_index(self.m)
            if chosen != med:
                yaw_cmd = paper_yaw_rad(yaw, chosen, self.m, math.radians(cfg.step_deg))
            elif cfg.paper_goal_seeking:
                yaw_cmd = yaw + paper_goal_turn_rad(p, goal_bearing, cfg.paper_tie_tolerance,
                                                    self.hfov)
            else:  # Algorithm 1: the median sector keeps yaw <- currYaw
                yaw_cmd = yaw
            mode = "cruise" if chosen == med else "avoid"
            cmd = self._command(now_ns, source_ns, cap, yaw_cmd, yaw_cmd, altitude)
            return self._output(now_ns, cmd, mode, sensors, "paper minYawCost", source_ns,
                                p=p, chosen=chosen, desired=med, cap=cap, dist=dist)
        if cfg.mode in ("px4-cp", "ardupilot-bendyruler"):
            return self._plan_baseline(now_ns, source_ns, state, p, sensors, lidar, cap,
                                       altitude, pos, goal_xy, goal_bearing, dist)
        profiles = [x for x in (lidar, camera) if x is not None and x.polar_range_m is not None]
        if cfg.mode == "foam" and profiles:
            return self._plan_fast(now_ns, source_ns, state, p, blind, sensors, profiles, cap,
                                   cruise, altitude, pos, goal_xy, goal_bearing, dist)
        # the sector planner; also foam's without any profile (eq. 1 alone)
        return self._plan_sector(now_ns, source_ns, state, p, blind, sensors, lidar, cap,
                                 cruise, altitude, pos, goal_xy, goal_bearing, dist)

    def _plan_baseline(self, now_ns: int, source_ns: int, state: VehicleState, p: np.ndarray,
                       sensors: str, lidar: SectorOccupancy | None, cap: float,
                       altitude: float, pos: np.ndarray, goal_xy: np.ndarray,
                       goal_bearing: float, dist: float) -> PlanOutput:
        """The autopilots' avoidance (services/planner/baselines.py), fed the same scan."""
        yaw = state.yaw_rad
        if lidar is None or lidar.polar_range_m is None:  # no scan: hold, as they would
            cmd = self._command(now_ns, source_ns, 0.0, yaw, yaw, altitude)
            return self._output(now_ns, cmd, "stop", sensors, "no scan", source_ns, p=p,
                                dist=dist)
        points = baselines.obstacle_points(lidar.polar_range_m, pos, yaw)
        vel = np.array(state.velocity_enu_m_s[:2])
        if self.cfg.mode == "px4-cp":
            age = max(0.0, (now_ns - lidar.stamp_ns) / 1e9)
            c = baselines.px4_collision_prevention(points, pos, vel, yaw + goal_bearing, cap,
                                                   age)
        else:
            c = baselines.ardupilot_bendyruler(self._bendyruler, points, pos, vel, goal_xy, cap)
        rel = wrap_angle(c.course_rad - yaw)
        mode = motion_mode(c.speed_m_s, c.course_rad, yaw + goal_bearing)
        cmd = self._command(now_ns, source_ns, c.speed_m_s, c.course_rad, c.course_rad,
                            altitude)
        return self._output(now_ns, cmd, mode, sensors, c.reason, source_ns, p=p,
                            chosen=int(sector_of_bearing(rel, self.m, self.hfov)),
                            cap=c.speed_m_s, dist=dist)

    def _plan_fast(self, now_ns: int, source_ns: int, state: VehicleState, p: np.ndarray,
                   blind: np.ndarray, sensors: str, profiles: list[SectorOccupancy], cap: float,
                   cruise: float, altitude: float, pos: np.ndarray, goal_xy: np.ndarray,
                   goal_bearing: float, dist: float) -> PlanOutput:
        yaw = state.yaw_rad
        goal_course = yaw + goal_bearing
        if self.goal_directed:
            desired = goal_course
        else:  # back to the start-goal line
            carrot = carrot_enu(pos, self._start, goal_xy, self.cfg.carrot_m)
            desired = math.atan2(carrot[1] - pos[1], carrot[0] - pos[0])
        c = self.fast.plan(now_ns, state, profiles, p, blind, cruise, cap, desired, goal_xy,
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

    def _plan_sector(self, now_ns: int, source_ns: int, state: VehicleState, p: np.ndarray,
                   blind: np.ndarray, sensors: str, lidar: SectorOccupancy | None, cap: float,
                   cruise: float, altitude: float, pos: np.ndarray, goal_xy: np.ndarray,
                   goal_bearing: float, dist: float) -> PlanOutput:
        cfg, m, yaw = self.cfg, self.m, state.yaw_rad
        half = self.hfov / 2
        if self.goal_directed:
            carrot = carrot_enu(pos, self._start, goal_xy, cfg.carrot_m)
            desired_bearing = wrap_angle(math.atan2(*(carrot - pos)[::-1]) - yaw)
        else:
            desired_bearing = 0.0
        desired_bearing = self._escape_bearing(now_ns, dist, desired_bearing, lidar, goal_bearing)
        desired = int(sector_of_bearing(np.clip(desired_bearing, -half, half), m, self.hfov))
        # heading per sector: the exact desired bearing inside its own sector
        heading = self.bearings.copy()
        heading[desired] = float(np.clip(desired_bearing, -half, half))

        free = np.asarray(lidar.free_distance_m) if lidar is not None else np.full(m, np.inf)
        v_allowed = stopping_speed_m_s(free, cfg.max_decel_m_s2, cfg.reaction_time_s,
                                       cfg.velocity_tau_s)
        blocked = blind.copy()
        if self.clearance and lidar is not None:
            blocked |= (free < BLOCKED_FREE_M) | (v_allowed < 0.2 * min(cap, cruise))
        v_sector = np.minimum(v_allowed, cap) if self.speed_scaling else np.full(m, cap)
        if cfg.turn_sweep and self.speed_scaling and lidar is not None:
            v_sector = np.minimum(v_sector, self._sweep_speed(state, free))
        def cost_of(i: np.ndarray | int, head: np.ndarray | float) -> np.ndarray | float:
            c = p[i] + K_GOAL * np.abs(head - desired_bearing) / self.hfov
            if self.speed_scaling:
                c = c + K_SPEED * (1.0 - np.minimum(v_sector[i], cap) / max(cap, 1e-6))
            if self.clearance and lidar is not None:
                c = c + K_OPEN * np.exp(-free[i] / OPEN_SCALE_M)  # prefer open corridors
            return c

        cost = cost_of(np.arange(m), heading)
        # hysteresis holds the previous *world* course: the sector index is body-relative,
        # and keeping an index while the nose turns would keep turning the vehicle
        if self.hysteresis and self._prev_course is not None:
            rel = wrap_angle(self._prev_course - yaw)
            kept = int(sector_of_bearing(rel, m, self.hfov))
            if kept >= 0 and not blocked[kept]:
                heading[kept] = rel
                cost[kept] = cost_of(kept, rel) - cfg.hysteresis_cost

        if blocked.all():
            if self.stop_when_blocked:
                self._prev_course = None
                if self._blocked_since_ns is None:
                    self._blocked_since_ns = now_ns
                    # the side is chosen once per stop: re-choosing at every step between
                    # two views that each favour the other side rocks the vehicle in place,
                    # while turning on one way shows every heading within a full turn
                    left = float(np.mean(np.minimum(free[: m // 2], 20.0)))
                    right = float(np.mean(np.minimum(free[m // 2 + 1:], 20.0)))
                    self._stop_turn_rad = STOP_TURN_RAD if left >= right else -STOP_TURN_RAD
                best = int(np.argmax(free))
                if (now_ns - self._blocked_since_ns) / 1e9 > CREEP_AFTER_S and \
                        free[best] >= CREEP_MIN_FREE_M:  # a pocket: creep out, slowly
                    course = yaw + float(self.bearings[best])
                    cmd = self._command(now_ns, source_ns, CREEP_SPEED_M_S, course, course,
                                        altitude)
                    return self._output(now_ns, cmd, "stop", sensors, "creeping out",
                                        source_ns, p=p, blocked=blocked, chosen=best,
                                        desired=desired, cap=CREEP_SPEED_M_S, dist=dist)
                turn = self._stop_turn_rad
                cmd = self._command(now_ns, source_ns, 0.0, yaw + turn, yaw + turn, altitude)
                return self._output(now_ns, cmd, "stop", sensors, "no free sector", source_ns,
                                    p=p, blocked=blocked, chosen=-1, desired=desired, cap=0.0,
                                    dist=dist)
            blocked = np.zeros(m, bool)
        self._blocked_since_ns = None
        cost[blocked] = np.inf
        chosen = int(np.argmin(cost))
        bearing = float(heading[chosen])
        self._prev_course = yaw + bearing
        speed = float(v_sector[chosen])
        if self.goal_directed and abs(desired_bearing) > half:
            # the goal is beside or behind: flying on takes the vehicle away from it, so
            # slow down and turn towards it (as far as the field of view reaches)
            edge = int(sector_of_bearing(np.clip(desired_bearing, -half, half), m, self.hfov))
            if not blocked[edge]:
                chosen, bearing = edge, float(heading[edge])
                self._prev_course = yaw + bearing
            speed = min(speed, FACE_GOAL_SPEED_M_S)
        if self.speed_scaling:
            turn_factor = max(TURN_SLOWDOWN_MIN, math.cos(min(abs(bearing), math.pi / 2)))
            speed *= turn_factor
        speed = float(min(speed, cap))
        if self.speed_scaling and lidar is not None:
            speed = min(speed, self._momentum_cap(state, v_allowed))
        yaw_cmd = yaw + bearing
        mode = "cruise" if chosen == desired and not self._escape_side else "avoid"
        reason = "escape" if self._escape_side else ("on course" if mode == "cruise"
                                                     else "avoiding")
        cmd = self._command(now_ns, source_ns, speed, yaw_cmd, yaw_cmd, altitude)
        return self._output(now_ns, cmd, mode, sensors, reason, source_ns, p=p, blocked=blocked,
                            chosen=chosen, desired=desired, cap=speed, dist=dist)

    def _sweep_speed(self, state: VehicleState, free: np.ndarray) -> np.ndarray:
        """Per candidate sector: the speed safe in every sector between the one the
        velocity points into now and the candidate. Turning, the velocity sweeps through
        them all while momentum still carries the vehicle: a far-left opening reached
        across a tree 2 m ahead is not a free 12 m."""
        j = self._velocity_sector(state)
        if j is None:
            return np.full(self.m, np.inf)
        swept = np.array([free[min(i, j): max(i, j) + 1].min() for i in range(self.m)])
        c = self.cfg
        return stopping_speed_m_s(swept, c.max_decel_m_s2, c.reaction_time_s, c.velocity_tau_s)

    def _velocity_sector(self, state: VehicleState) -> int | None:
        """The sector the velocity points into (None: hovering, or outside the view)."""
        vx, vy = state.velocity_enu_m_s[:2]
        if math.hypot(vx, vy) < 0.5:
            return None
        bearing = wrap_angle(math.atan2(vy, vx) - state.yaw_rad)
        if abs(bearing) > self.hfov / 2:
            return None
        return int(sector_of_bearing(bearing, self.m, self.hfov))

    def _momentum_cap(self, state: VehicleState, v_allowed: np.ndarray) -> float:
        """A braking reflex: momentum still carries the vehicle along its current velocity,
        whatever the new command says, so the speed must also be safe in *that* sector."""
        j = self._velocity_sector(state)
        # not moving, or not seen in the sectors (the turn brings it into view)
        return math.inf if j is None else float(v_allowed[j])

    def _escape_bearing(self, now_ns: int, dist: float, desired: float,
                        lidar: SectorOccupancy | None, goal_bearing: float) -> float:
        """Bug-like escape: stuck for a while means follow the freer side for a while."""
        if not self.escape:
            return desired
        self._progress.append((now_ns, dist))
        horizon = now_ns - int(STALL_WINDOW_S * 1e9)
        while self._progress and self._progress[0][0] < horizon:
            self._progress.pop(0)
        if self._escape_side:
            elapsed = (now_ns - self._escape_since_ns) / 1e9
            if (dist < self._escape_entry_dist - ESCAPE_EXIT_GAIN_M and abs(goal_bearing) < 0.5) \
                    or elapsed > ESCAPE_MAX_S:
                self._escape_side = 0
                self._progress.clear()
            else:
                return goal_bearing + self._escape_side * math.pi / 2
        span_s = (self._progress[-1][0] - self._progress[0][0]) / 1e9 if self._progress else 0
        if span_s >= STALL_WINDOW_S * 0.95:
            best_before = self._progress[0][1]
            if best_before - min(d for _, d in self._progress) < STALL_PROGRESS_M:
                free = np.asarray(lidar.free_distance_m) if lidar is not None else None
                side = 1
                if free is not None:
                    m = len(free)
                    side = 1 if np.mean(np.minimum(free[: m // 2], 20)) >= \
                        np.mean(np.minimum(free[m // 2 + 1:], 20)) else -1
                self._escape_side = side
                self._escape_since_ns = now_ns
                self._escape_entry_dist = dist
                return goal_bearing + side * math.pi / 2
        return desired

    # ------------------------------------------------------------ helpers

    def _usable(self, occ: SectorOccupancy | None, now_ns: int, timeout_s: float,
                weight: float) -> SectorOccupancy | None:
        # perception configured with another geometry (an off-board node) is not fused
        if occ is None or weight <= 0 or occ.sectors != self.m or \
                not math.isclose(occ.hfov_rad, self.hfov, rel_tol=1e-6):
            return None
        if occ.source == "lidar" and all(occ.unknown):
            return None  # a lidar that measured nothing is no lidar: the camera flies alone
        return None if is_stale(occ.stamp_ns, now_ns, timeout_s) else occ

    def _failsafe(self, now_ns: int, reason: str) -> PlanOutput:
        cmd = None
        if not self._failsafe_sent:  # one stop command, then silence
            self._failsafe_sent = True
            alt = self.goal.position_enu_m[2] if self.goal else self.cfg.altitude_m
            cmd = self._command(now_ns, now_ns, 0.0, 0.0, 0.0, alt, hold=True)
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
