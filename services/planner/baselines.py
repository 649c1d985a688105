"""The reactive avoidance users would pick instead: PX4's and ArduPilot's, as planners.

Both get the same lidar scan as ``foam`` (the lidar core's 360 deg polar profile: the
nearest return per degree, body frame) and fly the same vehicle model; both point the
nose along the velocity, as the autopilots do with "yaw towards the waypoint".

``px4-cp`` -- PX4 Collision Prevention, the velocity version (PX4 <= 1.15,
``CollisionPrevention::modifySetpoint``): fly at the goal at the commanded speed; guide
the setpoint to the cheapest 10 deg bin within CP_GUIDE_ANG, cost
``50 CP_DIST |i - i0| - mean3(d) - d_i`` (cm); then for every bin b in front of the
setpoint ŝ (b·ŝ > 0) the speed is limited to
``min(MPC_XY_P d_stop, v_jerk(d_stop)) / (b·ŝ)`` with
``d_stop = max(0, d - d_keep - v∥ (CP_DELAY + data age))``, ``d_keep = max(d_min, CP_DIST)``,
``v_jerk(d) = (-β + sqrt(β² + 8 a d)) / 2``, ``β = 4 a² / j``.

``ardupilot-bendyruler`` -- AP_OABendyRuler over ArduPilot's simple avoidance ("slide"):
probe bearings ``ψ_dest ± 5° i`` (i <= 34, alternating sides) to a point at
``min(L, dist + 2)``; a bearing's margin is the smallest distance of that segment to an
obstacle; among the bearings whose margin exceeds OA_MARGIN_MAX the one closest to the
current course is tried first, and a second step from its end at 0 / ±45° towards the
goal must pass too; a change of more than CONT_ANGLE is resisted unless its margin is
CONT_RATIO times the old one's; the look-ahead grows ×1.1 after a full success, ×1.05
when only the first step succeeds and shrinks ×0.9 (not below L / 2) when none does.
The velocity towards the chosen point then slides along obstacles: for each obstacle
direction u with v·u > v_max, ``v += u (v_max - v·u)``, with
``v_max = sqrt_controller(d - AVOID_MARGIN, POS_XY_P, accel)``.

The parameter values are the autopilots' defaults unless said (docs/results.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from foam_common.sectors import polar_bearings_rad, wrap_angle

BIN_RAD = math.radians(10.0)  # both autopilots' obstacle maps, at 10 deg

# PX4 (defaults of PX4 v1.13; CP_DIST is off (-1) by default and must be set: 0.8 m keeps
# 0.5 m between the 0.3 m vehicle radius and a trunk)
CP_DIST_M = 0.8
CP_DELAY_S = 0.4
CP_GUIDE_ANG_RAD = math.radians(30.0)
MPC_XY_P = 0.95
MPC_ACC_HOR_M_S2 = 3.0
MPC_JERK_MAX_M_S3 = 8.0
SENSOR_MIN_M = 0.2  # the RPLIDAR S1's minimum range

# ArduPilot (ArduCopter 4.x defaults)
OA_BR_LOOKAHEAD_M = 15.0
OA_MARGIN_MAX_M = 2.0
OA_BR_CONT_ANGLE_RAD = math.radians(75.0)
OA_BR_CONT_RATIO = 1.5
BR_STEP_RAD = math.radians(5.0)
BR_STEPS = 34
BR_SECOND_STEP_RAD = (0.0, math.radians(45.0), -math.radians(45.0))
AVOID_MARGIN_M = 2.0
POS_XY_P = 1.0
AVOID_ACCEL_M_S2 = 2.5  # WPNAV_ACCEL


@dataclass(frozen=True)
class BaselineChoice:
    course_rad: float
    speed_m_s: float
    reason: str


def obstacle_points(polar_range_m: np.ndarray, pos: np.ndarray, yaw_rad: float,
                    max_range_m: float = 40.0) -> np.ndarray:
    """The polar profile's returns as world points (N, 2)."""
    r = np.asarray(polar_range_m, np.float64)
    k = r.size
    bearing = polar_bearings_rad(k) + yaw_rad
    hit = np.isfinite(r) & (r <= max_range_m)
    return np.stack([pos[0] + r[hit] * np.cos(bearing[hit]),
                     pos[1] + r[hit] * np.sin(bearing[hit])], axis=1)


def world_bins(points: np.ndarray, pos: np.ndarray, range_max_m: float
               ) -> tuple[np.ndarray, np.ndarray]:
    """Nearest distance per 10 deg world bin (bin 0 centred on +x): (directions, d)."""
    n = round(2 * math.pi / BIN_RAD)
    d = np.full(n, range_max_m)
    if len(points):
        rel = points - pos
        ang = np.arctan2(rel[:, 1], rel[:, 0])
        idx = np.round(ang / BIN_RAD).astype(int) % n
        np.minimum.at(d, idx, np.hypot(rel[:, 0], rel[:, 1]))
    centres = np.arange(n) * BIN_RAD
    return np.stack([np.cos(centres), np.sin(centres)], axis=1), d


# ------------------------------------------------------------------- PX4


def v_jerk_m_s(d_m: np.ndarray, accel: float, jerk: float) -> np.ndarray:
    beta = 4 * accel * accel / jerk
    return 0.5 * (-beta + np.sqrt(beta * beta + 8 * accel * np.maximum(d_m, 0.0)))


def px4_collision_prevention(points: np.ndarray, pos: np.ndarray, vel: np.ndarray,
                             goal_course_rad: float, cruise_m_s: float, data_age_s: float,
                             range_max_m: float = 40.0) -> BaselineChoice:
    dirs, d = world_bins(points, pos, range_max_m)
    n = len(d)
    # guidance: the cheapest bin within CP_GUIDE_ANG of the setpoint (costs in cm)
    i0 = round(goal_course_rad / BIN_RAD) % n
    span = round(CP_GUIDE_ANG_RAD / BIN_RAD)
    d_cm = d * 100.0
    best, best_cost = i0, math.inf
    for k in range(-span, span + 1):
        i = (i0 + k) % n
        mean3 = float(np.mean(d_cm[[(i - 1) % n, i, (i + 1) % n]]))
        cost = 50.0 * CP_DIST_M * abs(k) - mean3 - d_cm[i]
        if cost < best_cost:
            best, best_cost = i, cost
    course = goal_course_rad if best == i0 else float(best * BIN_RAD)
    s_hat = np.array([math.cos(course), math.sin(course)])
    # the speed limit of every bin in front of the setpoint
    cos_bs = dirs @ s_hat
    front = cos_bs > 1e-3
    d_keep = max(SENSOR_MIN_M, CP_DIST_M)
    v_par = dirs @ vel
    d_stop = np.maximum(0.0, d - d_keep - np.maximum(v_par, 0.0) * (CP_DELAY_S + data_age_s))
    v_b = np.minimum(MPC_XY_P * d_stop, v_jerk_m_s(d_stop, MPC_ACC_HOR_M_S2,
                                                      MPC_JERK_MAX_M_S3))
    limit = float(np.min(v_b[front] / cos_bs[front])) if front.any() else math.inf
    speed = max(0.0, min(cruise_m_s, limit))
    return BaselineChoice(course, speed, "px4 collision prevention")


# ------------------------------------------------------------------- ArduPilot


def segment_margin_m(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest distance of each segment a[i] -> b[i] to any point (M,) ."""
    if not len(points):
        return np.full(len(b), math.inf)
    ab = b - a  # (M, 2)
    ap = points[None, :, :] - a[:, None, :]  # (M, N, 2)
    L2 = np.maximum((ab * ab).sum(axis=1), 1e-12)[:, None]
    t = np.clip((ap * ab[:, None, :]).sum(axis=2) / L2, 0.0, 1.0)
    closest = a[:, None, :] + t[..., None] * ab[:, None, :]
    return np.hypot(*(points[None] - closest).transpose(2, 0, 1)).min(axis=1)


def sqrt_controller_m_s(error_m: np.ndarray, p: float, accel: float) -> np.ndarray:
    """ArduPilot's sqrt_controller: linear near zero, sqrt of the braking distance beyond."""
    e = np.maximum(error_m, 0.0)
    linear = accel / (p * p)
    return np.where(e <= linear, e * p, np.sqrt(2 * accel * np.maximum(e - linear / 2, 0.0)))


class BendyRuler:
    """AP_OABendyRuler's state: the look-ahead and the last chosen bearing."""

    def __init__(self) -> None:
        self.lookahead_m = OA_BR_LOOKAHEAD_M
        self.prev_bearing: float | None = None

    def choose(self, points: np.ndarray, pos: np.ndarray, goal: np.ndarray,
               course_now_rad: float) -> tuple[float, str]:
        dist = float(np.hypot(*(goal - pos)))
        dest = math.atan2(goal[1] - pos[1], goal[0] - pos[0])
        probe_len = min(self.lookahead_m, dist + 2.0)
        deltas = [0.0] + [s * BR_STEP_RAD * i for i in range(1, BR_STEPS + 1) for s in (1, -1)]
        bearings = dest + np.array(deltas)
        ends = pos + probe_len * np.stack([np.cos(bearings), np.sin(bearings)], axis=1)
        margins = segment_margin_m(points, np.repeat(pos[None], len(ends), 0), ends)
        passing = np.flatnonzero(margins > OA_MARGIN_MAX_M)
        chosen, full = None, False
        order = sorted(passing, key=lambda i: abs(wrap_angle(bearings[i] - course_now_rad)))
        for i in order:
            to_goal = math.atan2(goal[1] - ends[i][1], goal[0] - ends[i][0])
            b2 = to_goal + np.array(BR_SECOND_STEP_RAD)
            ends2 = ends[i] + probe_len * np.stack([np.cos(b2), np.sin(b2)], axis=1)
            m2 = segment_margin_m(points, np.repeat(ends[i][None], len(ends2), 0), ends2)
            if (m2 > OA_MARGIN_MAX_M).any():
                chosen, full = int(i), True
                break
        if chosen is None and len(passing):
            chosen = int(order[0])
        if chosen is None:  # nothing passes: the largest margin
            chosen = int(np.argmax(margins))
        bearing = float(bearings[chosen])
        # resist a large change unless it is clearly better
        if self.prev_bearing is not None and \
                abs(wrap_angle(bearing - self.prev_bearing)) > OA_BR_CONT_ANGLE_RAD:
            prev_end = pos + probe_len * np.array([math.cos(self.prev_bearing),
                                                   math.sin(self.prev_bearing)])
            prev_margin = float(segment_margin_m(points, pos[None], prev_end[None])[0])
            if margins[chosen] < OA_BR_CONT_RATIO * prev_margin:
                bearing = self.prev_bearing
        if full:
            self.lookahead_m = min(OA_BR_LOOKAHEAD_M, self.lookahead_m * 1.1)
        elif len(passing):
            self.lookahead_m = min(OA_BR_LOOKAHEAD_M, self.lookahead_m * 1.05)
        else:
            self.lookahead_m = max(0.5 * OA_BR_LOOKAHEAD_M, self.lookahead_m * 0.9)
        self.prev_bearing = bearing
        return bearing, "bendyruler" if full else "bendyruler, first step only"


def slide_velocity(points: np.ndarray, pos: np.ndarray, v_des: np.ndarray,
                   range_max_m: float = 40.0) -> np.ndarray:
    """AC_Avoid's simple avoidance: the component of the velocity towards each obstacle
    direction is limited to what stops AVOID_MARGIN short of it."""
    dirs, d = world_bins(points, pos, range_max_m)
    v = v_des.astype(np.float64).copy()
    v_max = sqrt_controller_m_s(d - AVOID_MARGIN_M, POS_XY_P, AVOID_ACCEL_M_S2)
    for u, vm, dist in zip(dirs, v_max, d, strict=True):
        if dist >= range_max_m:
            continue
        along = float(v @ u)
        if along > vm:
            v = v + u * (vm - along)
    return v


def ardupilot_bendyruler(ruler: BendyRuler, points: np.ndarray, pos: np.ndarray,
                         vel: np.ndarray, goal: np.ndarray, cruise_m_s: float
                         ) -> BaselineChoice:
    speed_now = float(np.hypot(*vel))
    course_now = math.atan2(vel[1], vel[0]) if speed_now > 0.5 else \
        (ruler.prev_bearing if ruler.prev_bearing is not None else
         math.atan2(goal[1] - pos[1], goal[0] - pos[0]))
    bearing, reason = ruler.choose(points, pos, goal, course_now)
    v = slide_velocity(points, pos, cruise_m_s * np.array([math.cos(bearing),
                                                             math.sin(bearing)]))
    speed = float(np.hypot(*v))
    course = math.atan2(v[1], v[0]) if speed > 1e-3 else bearing
    return BaselineChoice(course, speed, reason)
