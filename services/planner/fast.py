"""The speed-keeping planner (``planner.mode = foam``): a dynamic window over the whole scan.

FOAM's promise is avoidance at a constant high speed by steering. The sector planner
(``planner.mode = sector``) looks at nine 10 deg wedges a few metres deep and brakes
into a trunk's corridor before turning; this one looks at the lidar's whole range all
round and at what the vehicle can really do, and steers early.

One decision, as in the dynamic window approach (Fox, Burgard and Thrun 1997) with a
multirotor's dynamics instead of a wheeled robot's arcs:

1. **Obstacles.** The lidar's polar profile (the nearest return per degree all round,
   uncapped: an RPLIDAR S1 sees 40 m) is placed in the world with the pose the vehicle
   had when the scan was taken (at 10 m/s a 0.1 s old scan is 1 m behind), and a
   Euclidean distance field is computed once per scan over the returns of the scans of
   the last ``SCAN_MEMORY_S`` (the metric camera's obstacles: ``camera_obstacle_memory_s``,
   as it ranges a thin limb only now and then; with ``camera_obstacle_hold_s`` that
   memory counts only while the camera looks at them). The memory matters because the
   lidar tilts with the vehicle: accelerating at 7 m/s pitches the nose ~20 deg down and
   the beams ahead meet the ground 5 m out, so one scan alone neither sees the tree at
   8 m nor the free space behind it, and judging by that scan alone made the vehicle
   brake, level off, see again, accelerate and pitch down: a 3 Hz limit cycle of the speed.
2. **Candidates.** Velocity commands: world courses every 5 deg all round, and the goal's
   own course, times speeds (the cruise speed, fractions of it, a creep speed).
3. **Rollout.** Each candidate is flown with the vehicle's velocity loop: a first-order
   lag of time constant ``tau`` (PX4: 1 / MPC_XY_VEL_P_ACC) whose acceleration saturates
   at the tilt limit, ``g tan(tilt)``. The velocity then moves along a straight line in
   velocity space, so position and velocity are closed-form in time (:func:`lag_rollout`).
   First the decision's delay (the scan's age + ``command_delay_s``) on the previous
   command, then the candidate for ``COMMIT_S``, then a full stop with the same model.
4. **Admissible** when that whole trajectory -- including the stop -- keeps the vehicle's
   radius plus ``safety_margin_m`` from every return and stays where the lidar could see
   (a tilted beam that met the ground saw nothing beyond). Since every decision keeps a
   way to stop inside known free space, braking is only needed when no steerable way
   exists, and then it is always possible.
5. **Cost** of an admissible candidate, lowest wins:
   ``1 - (v / v_cruise) cos(course - desired)`` (velocity made good towards the goal)
   ``+ K_GAP exp(-free / GAP_SCALE_M)`` (look-ahead: how far the course stays free, to the
   lidar's full range: steer into long gaps while they are far away)
   ``+ K_CLEAR exp(-(clearance - radius) / CLEAR_SCALE_M)`` (keep away from trunks)
   ``+ K_FUSED P(course)`` (eq. 3's fused occupancy of the sector the course lies in, so
   the camera has a say; outside the camera's view the largest P)
   ``+ K_TURN |course - previous course| / pi`` (hysteresis against dithering).
6. **Nothing admissible**: brake (speed 0) with the nose on the longest free course, so
   the camera looks where the vehicle will go next.

The camera's obstacles the lidar is blind to are held while out of the camera's view
(``camera_obstacle_hold_s``, ``camera_obstacle_hold_lidar_blind``, on by default;
``camera_obstacle_hold_within_m``). Options off by default (measured in docs/results.md,
"Session 11" and "Session 12"): a speed cap while the camera ranges obstacles where the
lidar saw free space well past them (``lidar_blind_speed_m_s``), and fast courses only near
the nose (``course_in_view_deg``).

Escape (``escape``): no progress for a while means a trap (a bugtrap's U, a dead end in
town) that no local choice leaves. Then the desired course comes from a wavefront over
the distance field's free cells towards the goal (:func:`wavefront_course`): the way out
of the U along its walls, until the vehicle is clearly closer to the goal than where it
got stuck.

All numpy/OpenCV, time passed in.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from foam_common.config import PlannerConfig
from foam_common.messages import SectorOccupancy, VehicleState
from foam_common.runtime import FUTURE_TOLERANCE_S
from foam_common.sectors import polar_bearings_rad, polar_bin, sector_of_bearing, wrap_angle

G = 9.81
FINE_STEP_RAD = math.radians(5.0)  # candidate courses within FINE_SPAN of the desired one
FINE_SPAN_RAD = math.radians(60.0)
COARSE_STEP_RAD = math.radians(10.0)  # and beyond it, all round
SPEED_FRACTIONS = (1.0, 0.75, 0.5, 0.3)  # of the cruise speed
CREEP_M_S = 0.6  # and a crawl for tight spots
COMMIT_S = 0.3  # a candidate is flown this long before its stop is checked: 3 decision
#                 periods of a 10 Hz lidar, so a late scan never finds the vehicle committed
#                 to a course it cannot leave
SAMPLE_DT_S = 0.06  # commit sampling (0.6 m at 10 m/s, less than the safety margin * 2)
BRAKE_SAMPLES = 20  # along the stop (0.45 m apart from 10 m/s, finer when slower)
GRID_RES_M = 0.2  # distance field cell
MIN_GAP_M = 0.05  # never plan closer than this to a return, margin or not
WAY_OUT_RANGE_M = 3.0  # nearer than that: the returns this near are checked one by one
WAY_OUT_GAIN_M = 0.05  # ... and the way out must end this much further from them
GRID_HALF_M = 24.0  # the field covers +-24 m around the scan's origin
LOOK_STEP_M = 0.4  # look-ahead ray march step
LOOK_MAX_M = 22.0
K_GAP, GAP_SCALE_M = 0.6, 8.0
K_CLEAR, CLEAR_SCALE_M = 0.35, 0.5
K_FUSED = 0.3
K_TURN = 0.25
STATE_HISTORY_S = 1.5  # poses kept to place a scan where it was taken
SCAN_MEMORY_S = 1.0  # scans whose returns and sight still count (a static world)
STALL_WINDOW_S = 4.0  # escape: less than STALL_PROGRESS_M towards the goal in this long
STALL_PROGRESS_M = 1.0
ESCAPE_MAX_S = 20.0
ESCAPE_EXIT_GAIN_M = 1.0
GOAL_DECEL_SHARE = 0.5  # the final approach brakes at half the tilt limit's deceleration
GOAL_PASS_M = 0.6  # a velocity passing this close to the goal needs no slowing down
PROBE_BELOW_M_S = 0.3  # camera only and slower than this: probe for parallax
PROBE_M_S = 0.4
PROBE_CLEAR_M = 1.0  # ... while no known obstacle lies this far along the course
LIDAR_BLIND_PAST_M = 1.0  # the lidar saw free this far past a camera obstacle: blind there
LIDAR_BLIND_RANGE_M = 8.0  # camera obstacles this near count (far ones are less exact)
LIDAR_BLIND_SPREAD_BINS = 2  # the lidar's view beside the bearing counts too (a trunk's edge)
WAVEFRONT_EVERY_S = 0.5
WAVEFRONT_RES_M = 0.4
WAVEFRONT_LOOK_M = 2.0  # the escape course points at the best cell this far away


@dataclass(frozen=True)
class Choice:
    """What one decision chose, for the decision message and the tests."""

    course_rad: float  # world (ENU) course of the velocity
    speed_m_s: float
    yaw_rad: float
    admissible: int  # admissible candidates (0: nothing is, the vehicle brakes)
    escaping: bool
    reason: str


def lag_rollout(v0: np.ndarray, v_cmd: np.ndarray, t: np.ndarray, tau_s: float,
                a_max_m_s2: float) -> tuple[np.ndarray, np.ndarray]:
    """Displacement and velocity of a first-order velocity loop with saturated acceleration.

    ``v0`` (C, 2) initial velocities, ``v_cmd`` (C, 2) commands, ``t`` (K,) times: returns
    displacement (C, K, 2) and velocity (C, K, 2). The acceleration ``(v_cmd - v) / tau``,
    limited to ``a_max``, always points at ``v_cmd``, so the velocity runs along the
    straight line from ``v0`` to ``v_cmd``: the error's magnitude falls linearly at
    ``a_max`` while above ``a_max tau``, then decays exponentially.
    """
    d = v0 - v_cmd
    e0 = np.hypot(d[:, 0], d[:, 1])[:, None]  # (C, 1)
    unit = np.divide(d, e0, out=np.zeros_like(d), where=e0 > 1e-9)[:, None, :]
    e1 = np.minimum(e0, a_max_m_s2 * tau_s)
    t1 = (e0 - e1) / a_max_m_s2
    tt = t[None, :]
    sat = tt < t1
    decay = np.exp(-np.maximum(tt - t1, 0.0) / tau_s)
    e = np.where(sat, e0 - a_max_m_s2 * tt, e1 * decay)
    integral = np.where(sat, e0 * tt - 0.5 * a_max_m_s2 * tt * tt,
                        e0 * t1 - 0.5 * a_max_m_s2 * t1 * t1 + e1 * tau_s * (1.0 - decay))
    vel = v_cmd[:, None, :] + unit * e[..., None]
    disp = v_cmd[:, None, :] * tt[..., None] + unit * integral[..., None]
    return disp, vel


def stop_distance_m(speed_m_s: np.ndarray, tau_s: float, a_max_m_s2: float) -> np.ndarray:
    """How far the same loop travels from ``speed_m_s`` to a standstill (along a straight
    line: commanded zero, the velocity shrinks without turning)."""
    e1 = np.minimum(speed_m_s, a_max_m_s2 * tau_s)
    t1 = (speed_m_s - e1) / a_max_m_s2
    return speed_m_s * t1 - 0.5 * a_max_m_s2 * t1 * t1 + e1 * tau_s


def arrival_speed_m_s(pos: np.ndarray, vel: np.ndarray, goal: np.ndarray, decel_m_s2: float,
                      pass_m: float) -> float:
    """The speed allowed on the way in: unlimited while the current velocity already
    passes within ``pass_m`` of the goal (0: never, the vehicle arrives stopped, as a
    mission that lands there needs); otherwise one from which the vehicle can stop at the
    goal, so it turns onto the goal instead of circling it (a vehicle at 10 m/s turns on a
    15 m circle)."""
    to_goal = goal - pos
    dist = float(np.hypot(*to_goal))
    speed = float(np.hypot(*vel))
    if speed > 0.5:
        along = float(np.dot(to_goal, vel)) / speed
        miss = abs(float(to_goal[0] * vel[1] - to_goal[1] * vel[0])) / speed
        if along > 0 and miss < pass_m:
            return math.inf
    return math.sqrt(2 * decel_m_s2 * dist)


class DistanceField:
    """Distance to the nearest return on a world-aligned grid around one scan's origin."""

    def __init__(self, points_xy: np.ndarray, origin_xy: np.ndarray) -> None:
        n = round(2 * GRID_HALF_M / GRID_RES_M)
        self.n, self.origin = n, origin_xy - GRID_HALF_M  # world xy of cell (0, 0)'s corner
        free = np.full((n, n), 255, np.uint8)
        if len(points_xy):
            ij = np.floor((points_xy - self.origin) / GRID_RES_M).astype(np.int64)
            inside = ((ij >= 0) & (ij < n)).all(axis=1)
            free[ij[inside, 1], ij[inside, 0]] = 0  # rows are y
        self.empty = bool(free.all())
        if self.empty:
            self.dist = np.full((n, n), np.inf, np.float32)
        else:
            # cell centres to the nearest occupied cell centre; a return lies anywhere in
            # its cell, so half a cell's diagonal is taken off (never optimistic)
            self.dist = cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_5) * \
                GRID_RES_M - GRID_RES_M * 0.71

    def at(self, xy: np.ndarray) -> np.ndarray:
        """Distance at world points (..., 2); beyond the grid, the distance at its edge
        (a stop is never that long: the grid reaches 24 m)."""
        ij = ((xy - self.origin) * (1.0 / GRID_RES_M)).astype(np.int64)
        np.clip(ij, 0, self.n - 1, out=ij)
        return self.dist[ij[..., 1], ij[..., 0]]


def wavefront_course(field: DistanceField, pos: np.ndarray, goal: np.ndarray,
                     clear_m: float) -> float | None:
    """The course out of a trap: the direction of the shortest way to the goal over the
    field's free cells (those ``clear_m`` from every return), the cells at its edge
    starting at their straight distance to the goal. None when no free way leaves."""
    k = round(WAVEFRONT_RES_M / GRID_RES_M)
    n = field.n // k
    coarse = field.dist[: n * k, : n * k].reshape(n, k, n, k).min(axis=(1, 3))
    free = coarse >= clear_m
    res = WAVEFRONT_RES_M
    gx, gy = np.meshgrid(field.origin[0] + (np.arange(n) + 0.5) * res,
                         field.origin[1] + (np.arange(n) + 0.5) * res)  # [row = y, col = x]
    cost = np.full((n, n), np.inf)
    edge = np.zeros((n, n), bool)
    edge[0, :] = edge[-1, :] = edge[:, 0] = edge[:, -1] = True
    gi = np.floor((goal - field.origin) / res).astype(int)
    if ((gi >= 0) & (gi < n)).all():
        edge[gi[1], gi[0]] = True
    seed = edge & free
    cost[seed] = np.hypot(gx[seed] - goal[0], gy[seed] - goal[1])
    diag = res * math.sqrt(2)
    steps = [(0, 1, res), (0, -1, res), (1, 0, res), (-1, 0, res),
             (1, 1, diag), (1, -1, diag), (-1, 1, diag), (-1, -1, diag)]
    for _ in range(4 * n):
        new = cost.copy()
        for di, dj, c in steps:
            shifted = np.full((n, n), np.inf)
            src = cost[max(di, 0): n + min(di, 0), max(dj, 0): n + min(dj, 0)]
            shifted[max(-di, 0): n + min(-di, 0), max(-dj, 0): n + min(-dj, 0)] = src + c
            np.minimum(new, shifted, out=new)
        new[~free] = np.inf
        if np.array_equal(new, cost):
            break
        cost = new
    # the best cell on a ring around the vehicle
    ring = np.hypot(gx - pos[0], gy - pos[1])
    near = (np.abs(ring - WAVEFRONT_LOOK_M) < res) & np.isfinite(cost)
    if not near.any():
        return None
    i = np.argmin(np.where(near, cost, np.inf))
    return math.atan2(gy.flat[i] - pos[1], gx.flat[i] - pos[0])


class FastPlanner:
    """The dynamic-window decision; stateful over the flight (previous course, poses,
    the field of the last scan, escape)."""

    def __init__(self, cfg: PlannerConfig, sectors: int, hfov_rad: float, *,
                 lookahead: bool, clearance: bool, hysteresis: bool, speed_scaling: bool,
                 escape: bool) -> None:
        self.cfg, self.m, self.hfov = cfg, sectors, hfov_rad
        self.lookahead, self.clearance, self.hysteresis = lookahead, clearance, hysteresis
        self.speed_scaling, self.escape = speed_scaling, escape
        self.a_max = G * math.tan(math.radians(cfg.tilt_max_deg))
        self.tau = max(cfg.velocity_tau_s, 0.05)
        self.radius = cfg.vehicle_radius_m
        fine = np.arange(-FINE_SPAN_RAD, FINE_SPAN_RAD + 1e-9, FINE_STEP_RAD)
        coarse = np.arange(FINE_SPAN_RAD + COARSE_STEP_RAD, math.pi + 1e-9, COARSE_STEP_RAD)
        self.course_offsets = np.concatenate([fine, coarse, -coarse])  # from the desired
        self.reset()

    def reset(self) -> None:
        self._poses: deque[tuple[int, float, float, float]] = deque()
        self._field: DistanceField | None = None
        self._last_stamp: dict[str, int] = {}  # per sensor, its newest profile's stamp
        # the last scans (either sensor's): (stamp, returns in the world, origin, yaw, how
        # far each bin saw free space, sensor)
        self._scans: deque[tuple[int, np.ndarray, np.ndarray, float, np.ndarray, str]] = \
            deque()
        # the camera's obstacles once its scan is forgotten, oldest first: where (N, 2),
        # when ranged, and how long each has been in the camera's view since
        self._cam_pts = np.zeros((0, 2))
        self._cam_stamp_ns = np.zeros(0, np.int64)
        self._cam_in_view_s = np.zeros(0)
        self._cam_holdable = np.zeros(0, bool)  # camera_obstacle_hold_s applies to it
        # per camera profile still in the scans: which of its points the lidar is blind to
        self._cam_blind_by_stamp: dict[int, np.ndarray] = {}
        self._cam_aged_to_ns: int | None = None  # the newest stamp their ages count to
        self._lidar_blind_until_ns = -1  # the lidar-blind speed cap holds until then
        self._prev_course: float | None = None
        self._last_cmd: np.ndarray | None = None  # None: the vehicle keeps its velocity
        self._progress: deque[tuple[int, float]] = deque()
        self._escape_since: int | None = None
        self._escape_entry_m = math.inf
        self._escape_course: float | None = None
        self._wavefront_ns = -(10**18)

    # ------------------------------------------------------------ inputs

    def note_state(self, state: VehicleState) -> None:
        self._poses.append((state.stamp_ns, *state.position_enu_m[:2], state.yaw_rad))
        while self._poses and state.stamp_ns - self._poses[0][0] > STATE_HISTORY_S * 1e9:
            self._poses.popleft()

    def _pose_at(self, stamp_ns: int) -> tuple[float, float, float]:
        best = self._poses[-1]
        for p in reversed(self._poses):  # the newest pose not after the stamp
            best = p
            if p[0] <= stamp_ns:
                break
        return best[1], best[2], best[3]

    def _update_field(self, profiles: Sequence[SectorOccupancy]) -> None:
        """Remember each new profile (the lidar's scan, the metric camera's view) and
        rebuild the field over the returns of every sensor's remembered profiles: a place
        either sensor sees an obstacle at is an obstacle."""
        newest_pose_ns = self._poses[-1][0] if self._poses else None
        new = [p for p in profiles if p.polar_range_m is not None and
               self._last_stamp.get(p.source) != p.stamp_ns and  # and not from before a
               (newest_pose_ns is None or  # backward step of the clock
                p.stamp_ns <= newest_pose_ns + FUTURE_TOLERANCE_S * 1e9)]
        if not new:
            return
        for p in new:
            self._last_stamp[p.source] = p.stamp_ns
            pts = self._remember(p)
            if p.source == "camera":
                self._note_lidar_blind(p.stamp_ns, pts)
        newest = max(s[0] for s in self._scans)
        while newest - self._scans[0][0] > SCAN_MEMORY_S * 1e9:
            old = self._scans.popleft()
            if old[5] == "camera" and len(old[1]):
                self._cam_pts = np.concatenate([self._cam_pts, old[1]])
                self._cam_stamp_ns = np.concatenate(
                    [self._cam_stamp_ns, np.full(len(old[1]), old[0], np.int64)])
                self._cam_in_view_s = np.concatenate([self._cam_in_view_s,
                                                      np.zeros(len(old[1]))])
                # ranged near (a point's error grows with its range) and, with the
                # lidar-blind test, unseen by the lidar (what it sees it keeps seeing)
                holdable = np.hypot(*(old[1] - old[2]).T) <= \
                    self.cfg.camera_obstacle_hold_within_m
                blind = self._cam_blind_by_stamp.pop(old[0], None)
                if blind is not None:
                    holdable &= blind
                self._cam_holdable = np.concatenate([self._cam_holdable, holdable])
        self._age_camera_obstacles(newest)
        self._field = DistanceField(self._returns(), self._scans[-1][2])

    def _age_camera_obstacles(self, newest_ns: int) -> None:
        """Forget the camera's obstacles after ``camera_obstacle_memory_s``; with
        ``camera_obstacle_hold_s``, that memory counts only while a point is in the
        camera's view (what it cannot look at it cannot range again: a pane beside a
        vehicle that hovers, turning, is still there when the nose comes round to it),
        and a point out of view is kept up to the hold."""
        cfg = self.cfg
        age_ns = newest_ns - self._cam_stamp_ns
        if cfg.camera_obstacle_hold_s <= 0:
            keep = age_ns <= cfg.camera_obstacle_memory_s * 1e9
        else:
            if self._cam_aged_to_ns is not None and len(self._cam_pts) and self._poses:
                _, x, y, yaw = self._poses[-1]
                bearing = np.arctan2(self._cam_pts[:, 1] - y, self._cam_pts[:, 0] - x)
                in_view = np.abs(wrap_angle(bearing - yaw)) <= self.hfov / 2
                step_s = max(0.0, (newest_ns - self._cam_aged_to_ns) / 1e9)
                self._cam_in_view_s = self._cam_in_view_s + np.where(in_view, step_s, 0.0)
            hold_s = np.where(self._cam_holdable,
                              max(cfg.camera_obstacle_hold_s, cfg.camera_obstacle_memory_s),
                              cfg.camera_obstacle_memory_s)
            keep = (self._cam_in_view_s <= cfg.camera_obstacle_memory_s) & \
                (age_ns <= hold_s * 1e9)
        self._cam_aged_to_ns = newest_ns
        if not keep.all():
            self._cam_pts, self._cam_stamp_ns, self._cam_in_view_s, self._cam_holdable = \
                self._cam_pts[keep], self._cam_stamp_ns[keep], self._cam_in_view_s[keep], \
                self._cam_holdable[keep]

    def _returns(self) -> np.ndarray:
        """Every remembered obstacle point in the world (N, 2): the scans' returns and the
        camera's older obstacles."""
        return np.concatenate([np.zeros((0, 2))] + [s[1] for s in self._scans] +
                              [self._cam_pts])

    def _lidar_free_past(self, pts: np.ndarray) -> np.ndarray | None:
        """Per camera obstacle (world points): how far the newest lidar scan saw free space
        past it (negative: short of it; -inf beyond the test's range) — what its plane
        misses (a limb above it) or its beams pass through (glass) it sees past. None
        without a lidar scan."""
        lidars = [s for s in self._scans if s[5] == "lidar"]
        if not lidars:
            return None
        _, _, origin, yaw, seen, _ = lidars[-1]
        rel = pts - origin
        rng = np.hypot(rel[:, 0], rel[:, 1])
        b = polar_bin(np.arctan2(rel[:, 1], rel[:, 0]) - yaw, len(seen))
        spread = np.arange(-LIDAR_BLIND_SPREAD_BINS, LIDAR_BLIND_SPREAD_BINS + 1)
        lidar_free = seen[(b[:, None] + spread[None]) % len(seen)].min(axis=1)
        return np.where(rng <= LIDAR_BLIND_RANGE_M, lidar_free - rng, -np.inf)

    def _note_lidar_blind(self, stamp_ns: int, pts: np.ndarray) -> None:
        """Enough camera obstacles in one frame that the lidar is blind to (free
        ``LIDAR_BLIND_PAST_M`` past them) cap the speed for ``lidar_blind_hold_s``; with
        ``camera_obstacle_hold_lidar_blind``, which of them the hold may keep (free
        ``camera_obstacle_hold_lidar_past_m`` past them). Without a lidar scan none: the
        test has nothing to ask, and holding every point the camera alone ranged kept its
        mis-ranged ones for 20 s (camera-only and lidar-loss flights: slower, timeouts)."""
        cfg = self.cfg
        cap, hold = cfg.lidar_blind_speed_m_s > 0, cfg.camera_obstacle_hold_lidar_blind
        if not (cap or hold) or not len(pts):
            return  # (both off: no work per camera frame)
        past_m = self._lidar_free_past(pts)
        if hold:
            self._cam_blind_by_stamp[stamp_ns] = np.zeros(len(pts), bool) if past_m is None \
                else past_m >= cfg.camera_obstacle_hold_lidar_past_m
        if cap and past_m is not None and \
                int((past_m >= LIDAR_BLIND_PAST_M).sum()) >= cfg.lidar_blind_points:
            self._lidar_blind_until_ns = stamp_ns + int(cfg.lidar_blind_hold_s * 1e9)

    def _remember(self, profile: SectorOccupancy) -> np.ndarray:
        """Keep the profile's returns (placed in the world, which it returns) and view."""
        x, y, yaw = self._pose_at(profile.stamp_ns)
        r = np.asarray(profile.polar_range_m, np.float64)
        k = r.size
        bearing = polar_bearings_rad(k) + yaw
        hit = np.isfinite(r) & (r < GRID_HALF_M * 1.5)
        pts = np.stack([x + r[hit] * np.cos(bearing[hit]), y + r[hit] * np.sin(bearing[hit])],
                       axis=1)
        origin = np.array([x, y])
        seen = np.asarray(profile.polar_seen_m, np.float64) if profile.polar_seen_m is not None \
            else np.full(k, np.inf)
        # what this scan saw free: each bin up to its nearest return (behind it is unknown;
        # the return itself is kept at the margin through the field) or to the ground
        # kept in stamp order (the newest first when judging sight)
        i = len(self._scans)
        while i and self._scans[i - 1][0] > profile.stamp_ns:
            i -= 1
        self._scans.insert(i, (profile.stamp_ns, pts, origin, yaw, np.minimum(seen, r),
                              profile.source))
        return pts

    # ------------------------------------------------------------ one decision

    def plan(self, now_ns: int, state: VehicleState, profiles: Sequence[SectorOccupancy],
             p_fused: np.ndarray, blind: np.ndarray, cruise_m_s: float, cap_m_s: float,
             desired_rad: float, goal_xy: np.ndarray, dist_m: float) -> Choice:
        """``profiles``: the fresh sensor outputs with a polar profile (the lidar's, the
        metric camera's); ``desired_rad``: the world course the vehicle wants (the
        goal's, or a carrot's)."""
        self._update_field(profiles)
        lidars = [p for p in profiles if p.source == "lidar"]
        # the decision's delay counts from the scan's stamp; the camera's without a lidar
        basis = lidars or list(profiles)
        basis_ns = basis[0].stamp_ns if basis else now_ns
        field = self._field
        pos = np.array(state.position_enu_m[:2])
        v0 = np.array(state.velocity_enu_m_s[:2])
        yaw = state.yaw_rad
        desired, escaping = self._escape(now_ns, dist_m, desired_rad, pos, goal_xy, field)
        lidar_blind = now_ns <= self._lidar_blind_until_ns
        if lidar_blind:
            cap_m_s = min(cap_m_s, self.cfg.lidar_blind_speed_m_s)
        cap_m_s = min(cap_m_s, arrival_speed_m_s(
            pos, v0, goal_xy, GOAL_DECEL_SHARE * self.a_max,
            0.0 if self.cfg.arrive_stopped else GOAL_PASS_M))

        courses = desired + self.course_offsets
        if self.speed_scaling:
            speeds = sorted({min(cap_m_s, f * cruise_m_s) for f in SPEED_FRACTIONS} |
                            {min(cap_m_s, CREEP_M_S)}, reverse=True)
        else:
            speeds = [cap_m_s, min(cap_m_s, CREEP_M_S)]
        speeds = np.array([s for s in speeds if s > 0.05] or [0.0])
        cc, ss = np.meshgrid(courses, speeds, indexing="ij")  # (H, S)
        cc, ss = cc.ravel(), ss.ravel()
        v_cmd = np.stack([ss * np.cos(cc), ss * np.sin(cc)], axis=1)

        if field is None:  # no scan yet: nothing is known to be free
            clear, ok = np.zeros(len(cc)), np.zeros(len(cc), bool)
            free_along = np.zeros(len(courses))
        else:  # an empty field still has its sight limits (a lidar that sees the ground)
            clear, ok = self._admissible(now_ns - basis_ns, field, pos, v0, v_cmd, yaw)
            if self.cfg.course_in_view_deg > 0:
                # a course the camera is not looking along waits for the nose to turn to it
                ok &= (np.abs(wrap_angle(cc - yaw)) <= math.radians(self.cfg.course_in_view_deg)) \
                    | (ss <= CREEP_M_S + 1e-9)
            free_along = self._free_along(field, pos, courses) if self.lookahead else \
                np.full(len(courses), np.inf)

        if not ok.any() and not lidars and field is not None and \
                float(np.hypot(*v0)) < PROBE_BELOW_M_S and self._probe_clear(field, pos, desired):
            # the camera alone, hovering: parallax needs motion, so a still camera knows
            # nothing free. Creep along the desired course while no obstacle is known on it
            # (a metre at a walking pace); the view fills in as the vehicle moves.
            self._prev_course = desired
            self._last_cmd = PROBE_M_S * np.array([math.cos(desired), math.sin(desired)])
            return Choice(desired, PROBE_M_S, desired, 0, escaping,
                          "camera probe: moving to see depth")
        if not ok.any():
            # no steerable way: brake, nose on the longest free course
            best = int(np.argmax(np.minimum(free_along, LOOK_MAX_M) +
                                 0.1 * np.cos(courses - desired)))
            course = float(courses[best])
            self._prev_course = None
            self._last_cmd = np.zeros(2)
            return Choice(course, 0.0, course, 0, escaping, "no admissible way: braking")

        # velocity made good, against the fastest speed allowed now (so that near the goal,
        # where the arrival speed caps it, heading for the goal still counts as much)
        dev = np.cos(cc - desired)
        cost = 1.0 - (ss / max(float(speeds.max()), 1e-6)) * dev
        heading_index = np.repeat(np.arange(len(courses)), len(speeds))
        if self.lookahead:
            # free as far as the goal is as good as open: the goal's own neighbourhood
            # must not make the course at it look like a short gap
            gap = np.where(free_along >= dist_m, np.inf, free_along)
            cost = cost + K_GAP * np.exp(-np.minimum(gap, 1e3) / GAP_SCALE_M)[heading_index]
        if self.clearance:
            cost = cost + K_CLEAR * np.exp(-np.maximum(np.minimum(clear, 1e3) - self.radius,
                                                       0.0) / CLEAR_SCALE_M)
        cost = cost + K_FUSED * self._fused_cost(p_fused, blind, cc - yaw)
        if self.hysteresis and self._prev_course is not None:
            cost = cost + K_TURN * np.abs(wrap_angle(cc - self._prev_course)) / math.pi
        cost = np.where(ok, cost, np.inf)
        i = int(np.argmin(cost))
        course, speed = float(cc[i]), float(ss[i])
        self._prev_course = course
        self._last_cmd = v_cmd[i]
        reason = "escape" if escaping else "dynamic window"
        return Choice(course, speed, course, int(ok.sum()), escaping,
                      f"{reason}, lidar-blind cap" if lidar_blind else reason)

    def _admissible(self, age_ns: int, field: DistanceField,
                    pos: np.ndarray, v0: np.ndarray, v_cmd: np.ndarray, yaw: float
                    ) -> tuple[np.ndarray, np.ndarray]:
        """(clearance along each candidate's trajectory with its stop, admissible)."""
        cfg, tau, a = self.cfg, self.tau, self.a_max
        age_s = max(0.0, age_ns / 1e9)  # of the perception the decision rests on
        delay = cfg.command_delay_s + min(age_s, 0.5)
        # the delay: the previous command still flies (shared by every candidate)
        last = v0 if self._last_cmd is None else self._last_cmd
        d_delay, v_delay = lag_rollout(v0[None], last[None], np.array([delay]), tau, a)
        p1, v1 = pos + d_delay[0, 0], v_delay[0, 0]
        c = len(v_cmd)
        t_commit = np.arange(1, math.ceil(COMMIT_S / SAMPLE_DT_S) + 1) * SAMPLE_DT_S
        d_c, v_c = lag_rollout(np.repeat(v1[None], c, 0), v_cmd, t_commit, tau, a)
        p2, v2 = p1 + d_c[:, -1], v_c[:, -1]
        # the stop: towards zero the velocity keeps its direction, so the path is the
        # straight segment of the stopping distance, sampled evenly
        speed2 = np.hypot(v2[:, 0], v2[:, 1])
        unit = np.divide(v2, speed2[:, None], out=np.zeros_like(v2), where=speed2[:, None] > 0)
        frac = np.arange(1, BRAKE_SAMPLES + 1) / BRAKE_SAMPLES
        brake = stop_distance_m(speed2, tau, a)[:, None, None] * frac[None, :, None] * \
            unit[:, None, :]
        traj = np.concatenate([p1 + d_c, p2[:, None] + brake], axis=1)  # (C, K, 2)
        # the delay's own path, once
        start = np.concatenate([pos[None], p1[None]])
        d_now = float(field.at(start).min())
        clear = np.minimum(field.at(traj).min(axis=1), d_now)
        # already closer than the margin (a gust, a late scan): accept only what gets no
        # closer still, so the vehicle can leave (allowing a little closer each decision
        # was a ratchet: a vehicle dithering in a pocket crept onto a trunk)
        need = min(self.radius + cfg.safety_margin_m, max(self.radius + MIN_GAP_M, d_now))
        ok = clear >= need
        if not ok.any() and d_now < self.radius + MIN_GAP_M:
            # nearer than any plan allows: nothing met ``need`` and the vehicle braked for
            # the rest of the flight (a 60 s timeout 1 cm from a trunk in the soak)
            ok = self._way_out(pos, traj, v_cmd)
        ok[ok] = self._seen_by_a_scan(traj[ok], pos, yaw)
        return clear, ok

    def _way_out(self, pos: np.ndarray, traj: np.ndarray, v_cmd: np.ndarray) -> np.ndarray:
        """Per candidate, for a vehicle nearer a return than any plan allows: at a crawl,
        never nearer to any return than now, and ending further away. Measured to the
        returns themselves: at this range the field's 0.2 m cells cannot tell a move
        along a trunk from one into it."""
        ok = np.zeros(len(traj), bool)
        pts = self._returns()
        d_pts = np.hypot(*(pts - pos).T)
        pts = pts[d_pts < WAY_OUT_RANGE_M]
        crawl = np.flatnonzero(np.hypot(v_cmd[:, 0], v_cmd[:, 1]) <= CREEP_M_S + 1e-9)
        if not len(pts) or not len(crawl):
            return ok
        d0 = float(d_pts.min())
        d_traj = np.linalg.norm(traj[crawl, :, None, :] - pts[None, None], axis=-1).min(axis=2)
        ok[crawl] = (d_traj.min(axis=1) >= d0 - 1e-3) & (d_traj[:, -1] >= d0 + WAY_OUT_GAIN_M)
        return ok

    def _probe_clear(self, field: DistanceField, pos: np.ndarray, course: float) -> bool:
        s = np.linspace(0.0, PROBE_CLEAR_M, 8)
        pts = pos + np.stack([np.cos(course) * s, np.sin(course) * s], axis=1)
        return bool(field.at(pts).min() >= self.radius + self.cfg.safety_margin_m)

    def _seen_by_a_scan(self, traj: np.ndarray, pos: np.ndarray, yaw: float) -> np.ndarray:
        """Per trajectory: every point lies where one of the remembered scans (either
        sensor's) saw free space -- in front of the bin's nearest return, and short of
        where a tilted beam met the ground. What a trunk hides is not known to be free: in
        a dense forest a trunk that a nearer one hid appears inside the stopping distance,
        and a stop planned through the hidden space is no stop at all (seen: forest-dense
        seed 1007 at 10 m/s, pitched 30 deg accelerating, before this check).

        Whose view counts: beside a measuring lidar (one remembered) the lidar's alone --
        the camera's is a lower bound from parallax, and with it trunks got through when the
        plane, pitched accelerating, saw short (forest-dense at 10 m/s: 15 of 50 episodes
        collided, none with the lidar's view alone); the camera's obstacles count all the
        same, through the field. The camera's view flies the vehicle once no lidar measures
        (or with ``planner.camera_frees``, as before). With ``planner.camera_confirms`` and
        both sensors remembered, a point inside the camera's view (from ``pos``, ``yaw``)
        must be seen free by both: the lidar's plane says nothing of what hangs above or
        below it, and its beam passes through glass."""
        lidar_scans = [s for s in self._scans if s[5] == "lidar"]
        camera_scans = [s for s in self._scans if s[5] == "camera"]
        if self.cfg.camera_confirms and lidar_scans and camera_scans:
            lidar = self._visible(traj, lidar_scans)
            camera = self._visible(traj, camera_scans)
            rel = traj - pos
            in_view = np.abs(wrap_angle(np.arctan2(rel[..., 1], rel[..., 0]) - yaw)) <= \
                self.hfov / 2
            return (lidar & (camera | ~in_view)).all(axis=1)
        scans = lidar_scans if lidar_scans and not self.cfg.camera_frees else self._scans
        return self._visible(traj, scans).all(axis=1)

    @staticmethod
    def _visible(traj: np.ndarray, scans: Sequence) -> np.ndarray:
        visible = np.zeros(traj.shape[:2], bool)
        for _, _, origin, yaw0, limit, _ in reversed(scans):  # the newest first
            todo = ~visible
            if not todo.any():
                break
            rel = traj[todo] - origin
            rng = np.hypot(rel[:, 0], rel[:, 1])
            b = polar_bin(np.arctan2(rel[:, 1], rel[:, 0]) - yaw0, limit.size)
            visible[todo] = rng <= limit[b]
        return visible

    def _free_along(self, field: DistanceField, pos: np.ndarray, courses: np.ndarray
                    ) -> np.ndarray:
        """How far a disc of the vehicle's radius + margin travels along each course."""
        s = np.arange(1, int(LOOK_MAX_M / LOOK_STEP_M) + 1) * LOOK_STEP_M
        d = np.stack([np.cos(courses), np.sin(courses)], axis=1)
        pts = pos + d[:, None, :] * s[None, :, None]
        blocked = field.at(pts) < self.radius + self.cfg.safety_margin_m
        first = np.where(blocked.any(axis=1), blocked.argmax(axis=1), -1)
        return np.where(first >= 0, s[np.maximum(first, 0)], np.inf)

    def _fused_cost(self, p: np.ndarray, blind: np.ndarray, rel_rad: np.ndarray
                    ) -> np.ndarray:
        """Eq. 3's fused occupancy of the sector a course lies in (relative to the nose);
        outside the camera's view, or blind there: the largest occupancy."""
        sector = sector_of_bearing(wrap_angle(rel_rad), self.m, self.hfov)
        worst = float(p.max()) if p.size else 0.0
        inside = sector >= 0
        val = np.where(inside, p[np.maximum(sector, 0)], worst)
        return np.where(inside & ~blind[np.maximum(sector, 0)], val, worst)

    def _escape(self, now_ns: int, dist_m: float, desired: float, pos: np.ndarray,
                goal_xy: np.ndarray, field: DistanceField | None) -> tuple[float, bool]:
        if not self.escape:
            return desired, False
        self._progress.append((now_ns, dist_m))
        while self._progress and now_ns - self._progress[0][0] > STALL_WINDOW_S * 1e9:
            self._progress.popleft()
        if self._escape_since is not None:
            elapsed = (now_ns - self._escape_since) / 1e9
            if dist_m < self._escape_entry_m - ESCAPE_EXIT_GAIN_M or elapsed > ESCAPE_MAX_S:
                self._escape_since = None
                self._progress.clear()
                return desired, False
        else:
            span = (self._progress[-1][0] - self._progress[0][0]) / 1e9
            stalled = span >= 0.95 * STALL_WINDOW_S and \
                self._progress[0][1] - min(d for _, d in self._progress) < STALL_PROGRESS_M
            if not stalled or field is None:
                return desired, False
            self._escape_since = now_ns
            self._escape_entry_m = dist_m
            self._escape_course = None
            self._wavefront_ns = -(10**18)
        if field is not None and now_ns - self._wavefront_ns >= WAVEFRONT_EVERY_S * 1e9:
            self._wavefront_ns = now_ns
            course = wavefront_course(field, pos, goal_xy, self.radius + self.cfg.safety_margin_m)
            if course is not None:
                self._escape_course = course
        return (self._escape_course if self._escape_course is not None else desired), True
