"""The ``foam`` planner's decision: a dynamic window over what the memory holds.

As in the dynamic window approach (Fox, Burgard and Thrun 1997), with a multirotor's
dynamics instead of a wheeled robot's arcs (docs/algorithm.md, "The foam planner"):

1. **Candidates**: world courses every 5 deg within 60 deg of the desired course and every
   10 deg beyond, all round, times speeds (the cruise speed, fractions of it, a crawl).
2. **Rollout**: each flown with the autopilot's velocity loop, a first-order lag of time
   constant ``tau`` whose acceleration saturates at the tilt limit (:func:`lag_rollout`,
   closed form): the decision's delay on the previous command, the candidate for
   ``COMMIT_S``, then a full stop with the same model.
3. **Admissible** when that whole trajectory, its stop included, keeps the vehicle's radius
   plus ``safety_margin_m`` from every remembered return and stays where a remembered
   profile saw free space. Every decision so keeps a way to stop inside known free space.
4. **Cost**, lowest wins: velocity made good towards the desired course, a look-ahead
   term for how far the course stays free, a clearance term, eq. 3's fused occupancy of
   the sector the course lies in, and a turn term against dithering.
5. **Nothing admissible**: brake, nose on the longest free course.

All numpy, time passed in.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from foam_common.config import PlannerConfig
from foam_common.messages import SectorOccupancy, VehicleState
from foam_common.sectors import polar_bin, sector_of_bearing, wrap_angle
from services.planner.escape import Escape
from services.planner.memory import DistanceField, ObstacleMemory
from services.planner.profiles import Profile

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
MIN_GAP_M = 0.05  # never plan closer than this to a return, margin or not
WAY_OUT_RANGE_M = 3.0  # nearer than that: the returns this near are checked one by one
WAY_OUT_GAIN_M = 0.05  # ... and the way out must end this much further from them
LOOK_STEP_M = 0.4  # look-ahead ray march step
LOOK_MAX_M = 22.0
K_GAP, GAP_SCALE_M = 0.6, 8.0
K_CLEAR, CLEAR_SCALE_M = 0.35, 0.5
K_FUSED = 0.3
K_TURN = 0.25
GOAL_DECEL_SHARE = 0.5  # the final approach brakes at half the tilt limit's deceleration
GOAL_PASS_M = 0.6  # a velocity passing this close to the goal needs no slowing down
PROBE_BELOW_M_S = 0.3  # camera only and slower than this: probe for parallax
PROBE_M_S = 0.4
PROBE_CLEAR_M = 1.0  # ... while no known obstacle lies this far along the course
MOVER_MARGIN_M = 0.4  # kept beyond the radius from where a mover will be
TRAFFIC_MARGIN_M = 0.5  # and beyond that from where another vehicle of the fleet will be
DWELL_S, DWELL_SAMPLES = 1.5, 6  # ... and for this long standing at the stop
T_COMMIT_S = np.arange(1, math.ceil(COMMIT_S / SAMPLE_DT_S) + 1) * SAMPLE_DT_S  # its samples
BRAKE_FRACTION = np.arange(1, BRAKE_SAMPLES + 1) / BRAKE_SAMPLES  # of the stop, per sample
LOOK_S_M = np.arange(1, int(LOOK_MAX_M / LOOK_STEP_M) + 1) * LOOK_STEP_M  # look-ahead steps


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
    dx, dy, vx, vy = lag_rollout_xy(v0, v_cmd, t, tau_s, a_max_m_s2)
    return np.stack([dx, dy], axis=-1), np.stack([vx, vy], axis=-1)


def lag_rollout_xy(v0: np.ndarray, v_cmd: np.ndarray, t: np.ndarray, tau_s: float,
                   a_max_m_s2: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`lag_rollout` as its x and y components, each (C, K): the decision's own form.
    Worked out as (K, C) and returned transposed: numpy runs its loops along the last
    axis, and a last axis of x, y pairs or of a few times is several times slower than
    one of the candidates."""
    cx, cy = v_cmd[None, :, 0], v_cmd[None, :, 1]  # (1, C)
    dx, dy = v0[None, :, 0] - cx, v0[None, :, 1] - cy
    e0 = np.hypot(dx, dy)
    ux, uy = _unit_xy(dx, dy, e0, 1e-9)
    e1 = np.minimum(e0, a_max_m_s2 * tau_s)
    t1 = (e0 - e1) / a_max_m_s2
    tt = t[:, None]  # (K, 1)
    sat = tt < t1
    decay = np.exp(-np.maximum(tt - t1, 0.0) / tau_s)
    e = np.where(sat, e0 - a_max_m_s2 * tt, e1 * decay)
    integral = np.where(sat, e0 * tt - 0.5 * a_max_m_s2 * tt * tt,
                        e0 * t1 - 0.5 * a_max_m_s2 * t1 * t1 + e1 * tau_s * (1.0 - decay))
    return ((cx * tt + ux * integral).T, (cy * tt + uy * integral).T, (cx + ux * e).T,
            (cy + uy * e).T)


def _unit_xy(x: np.ndarray, y: np.ndarray, length: np.ndarray, above: float
             ) -> tuple[np.ndarray, np.ndarray]:
    """(x, y) / length where the length is above ``above``, else (0, 0)."""
    longer = length > above
    length_or_1 = np.where(longer, length, 1.0)
    return np.where(longer, x / length_or_1, 0.0), np.where(longer, y / length_or_1, 0.0)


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


class DynamicWindow:
    """The decision, stateful over the flight: the memory, the previous command and
    course, the escape."""

    def __init__(self, cfg: PlannerConfig, sectors: int, hfov_rad: float) -> None:
        self.cfg, self.m, self.hfov = cfg, sectors, hfov_rad
        self.a_max = G * math.tan(math.radians(cfg.tilt_max_deg))
        self.tau = max(cfg.velocity_tau_s, 0.05)
        self.radius = cfg.vehicle_radius_m
        fine = np.arange(-FINE_SPAN_RAD, FINE_SPAN_RAD + 1e-9, FINE_STEP_RAD)
        coarse = np.arange(FINE_SPAN_RAD + COARSE_STEP_RAD, math.pi + 1e-9, COARSE_STEP_RAD)
        self.course_offsets = np.concatenate([fine, coarse, -coarse])  # from the desired
        self.memory = ObstacleMemory(cfg, hfov_rad)
        self.escape = Escape()
        self.reset()

    def reset(self) -> None:
        self.memory.reset()
        self.escape.reset()
        self._prev_course: float | None = None
        # the commands decided in the last ``command_delay_s``, (decision stamp, velocity):
        # what the autopilot flies until this decision's command reaches it
        self._sent: list[tuple[int, np.ndarray]] = []

    def note_state(self, state: VehicleState) -> None:
        self.memory.poses.note(state)

    def note_traffic(self, vid: str, state: VehicleState, right_of_way: bool) -> None:
        """Another vehicle's own state: flown around as a mover of this airframe's radius
        and ``TRAFFIC_MARGIN_M`` more (it steers too: its velocity now is a short guess);
        one without ``right_of_way`` over this vehicle only while it hovers or has not
        given way (:func:`~services.planner.movers.meets`)."""
        poses = self.memory.poses
        own = None if poses.newest is None else (np.array(poses.newest[1:3]),
                                                 np.array(poses.velocity_xy))
        self.memory.movers.note_traffic(vid, poses.to_memory(state.position_enu_m[:2]),
                                        np.array(state.velocity_enu_m_s[:2]),
                                        self.radius + TRAFFIC_MARGIN_M, state.stamp_ns,
                                        right_of_way, own)

    def plan(self, now_ns: int, state: VehicleState, profiles: Sequence[SectorOccupancy],
             p_fused: np.ndarray, blind: np.ndarray, cruise_m_s: float, cap_m_s: float,
             desired_rad: float, goal_xy: np.ndarray, dist_m: float) -> Choice:
        """``profiles``: the fresh sensor outputs with a polar profile (the lidar's, the
        metric camera's); ``desired_rad``: the world course the vehicle wants (the
        goal's, or a carrot's)."""
        cfg = self.cfg
        self.memory.update(profiles)
        lidars = [p for p in profiles if p.source == "lidar"]
        # the decision's delay counts from the scan's stamp; the camera's without a lidar
        basis = lidars or list(profiles)
        basis_ns = basis[0].stamp_ns if basis else now_ns
        field = self.memory.field
        # in the memory's frame, which a step of the estimate does not move
        pos = self.memory.poses.to_memory(state.position_enu_m[:2])
        goal_xy = self.memory.poses.to_memory(goal_xy)
        v0 = np.array(state.velocity_enu_m_s[:2])
        yaw = state.yaw_rad
        desired, escaping = desired_rad, False
        if cfg.escape:
            desired, escaping = self.escape.course(now_ns, dist_m, desired_rad, pos, goal_xy,
                                                   field, self.radius + cfg.safety_margin_m)
        cap_m_s = min(cap_m_s, arrival_speed_m_s(
            pos, v0, goal_xy, GOAL_DECEL_SHARE * self.a_max,
            0.0 if cfg.arrive_stopped else GOAL_PASS_M))

        courses = desired + self.course_offsets
        if cfg.speed_scaling:
            speeds = sorted({min(cap_m_s, f * cruise_m_s) for f in SPEED_FRACTIONS} |
                            {min(cap_m_s, CREEP_M_S)}, reverse=True)
        else:
            speeds = [cap_m_s, min(cap_m_s, CREEP_M_S)]
        speeds = np.array([s for s in speeds if s > 0.05] or [0.0])
        cc, ss = np.repeat(courses, len(speeds)), np.tile(speeds, len(courses))  # (H S,)
        v_cmd = np.stack([ss * np.cos(cc), ss * np.sin(cc)], axis=1)

        if field is None:  # no profile yet: nothing is known to be free
            clear, ok = np.zeros(len(cc)), np.zeros(len(cc), bool)
            free_along = np.zeros(len(courses))
        else:  # an empty field still has its sight limits (a lidar that sees the ground)
            clear, ok = self._admissible(now_ns, now_ns - basis_ns, field, pos, v0, v_cmd)
            free_along = self._free_along(field, pos, courses) if cfg.lookahead else \
                np.full(len(courses), np.inf)

        if not ok.any() and not lidars and field is not None and \
                float(np.hypot(*v0)) < PROBE_BELOW_M_S and self._probe_clear(field, pos, desired):
            # the camera alone, hovering: parallax needs motion, so a still camera knows
            # nothing free. Creep along the desired course while no obstacle is known on it
            # (a metre at a walking pace); the view fills in as the vehicle moves.
            self._prev_course = desired
            self._note_sent(now_ns, PROBE_M_S * np.array([math.cos(desired), math.sin(desired)]))
            return Choice(desired, PROBE_M_S, desired, 0, escaping,
                          "camera probe: moving to see depth")
        if not ok.any():
            # no steerable way: brake, nose on the longest free course
            best = int(np.argmax(np.minimum(free_along, LOOK_MAX_M) +
                                 0.1 * np.cos(courses - desired)))
            course = float(courses[best])
            self._prev_course = None
            self._note_sent(now_ns, np.zeros(2))
            return Choice(course, 0.0, course, 0, escaping, "no admissible way: braking")

        # velocity made good, against the fastest speed allowed now (so that near the goal,
        # where the arrival speed caps it, heading for the goal still counts as much)
        dev = np.cos(cc - desired)
        cost = 1.0 - (ss / max(float(speeds.max()), 1e-6)) * dev
        heading_index = np.repeat(np.arange(len(courses)), len(speeds))
        if cfg.lookahead:
            # free as far as the goal is as good as open: the goal's own neighbourhood
            # must not make the course at it look like a short gap
            gap = np.where(free_along >= dist_m, np.inf, free_along)
            cost = cost + K_GAP * np.exp(-np.minimum(gap, 1e3) / GAP_SCALE_M)[heading_index]
        if cfg.clearance:
            cost = cost + K_CLEAR * np.exp(-np.maximum(np.minimum(clear, 1e3) - self.radius,
                                                       0.0) / CLEAR_SCALE_M)
        cost = cost + K_FUSED * self._fused_cost(p_fused, blind, cc - yaw)
        if cfg.hysteresis and self._prev_course is not None:
            cost = cost + K_TURN * np.abs(wrap_angle(cc - self._prev_course)) / math.pi
        cost = np.where(ok, cost, np.inf)
        i = int(np.argmin(cost))
        course, speed = float(cc[i]), float(ss[i])
        self._prev_course = course
        self._note_sent(now_ns, v_cmd[i])
        return Choice(course, speed, course, int(ok.sum()), escaping,
                      "escape" if escaping else "dynamic window")

    def _admissible(self, now_ns: int, age_ns: int, field: DistanceField, pos: np.ndarray,
                    v0: np.ndarray, v_cmd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(clearance along each candidate's trajectory with its stop, admissible)."""
        cfg, tau, a = self.cfg, self.tau, self.a_max
        if cfg.in_flight_commands:
            # what flies until this decision's command arrives is the commands on their way;
            # the perception's age moves nothing (the state is the vehicle's now, and the
            # trunks stand still), and counting it moved the rollout's start 0.7 m between
            # decisions at 4.5 m/s as the scan aged (36-188 ms in real time)
            delay = cfg.command_delay_s
        else:  # the age of the perception the decision rests on too
            delay = cfg.command_delay_s + min(max(0.0, age_ns / 1e9), 0.5)
        # the delay (shared by every candidate): the commands already on their way fly
        p1, v1 = pos + 0.0, v0
        for start_s, end_s, v_sent in self._in_flight(now_ns, v0, delay):
            dx, dy, vx, vy = lag_rollout_xy(v1[None], v_sent[None], np.array([end_s - start_s]),
                                            tau, a)
            p1, v1 = p1 + np.array([dx[0, 0], dy[0, 0]]), np.array([vx[0, 0], vy[0, 0]])
        c, k = len(v_cmd), len(T_COMMIT_S)
        dx, dy, vx, vy = lag_rollout_xy(v1[None], v_cmd, T_COMMIT_S, tau, a)
        v2x, v2y = vx[:, -1], vy[:, -1]
        # the stop: towards zero the velocity keeps its direction, so the path is the
        # straight segment of the stopping distance, sampled evenly
        speed2 = np.hypot(v2x, v2y)
        ux, uy = _unit_xy(v2x, v2y, speed2, 0.0)
        brake = stop_distance_m(speed2, tau, a)[:, None] * BRAKE_FRACTION[None, :]  # (C, B)
        traj = np.empty((c, k + BRAKE_SAMPLES, 2))  # (C, K, 2): the commit, then the stop
        traj[:, :k, 0], traj[:, :k, 1] = p1[0] + dx, p1[1] + dy
        traj[:, k:, 0] = traj[:, k - 1, 0, None] + brake * ux[:, None]
        traj[:, k:, 1] = traj[:, k - 1, 1, None] + brake * uy[:, None]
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
        ok[ok] = self._seen(traj[ok])
        if self.memory.movers.moving and ok.any():
            ok = self._clear_of_movers(now_ns, delay, T_COMMIT_S, traj, speed2, ok)
        return clear, ok

    def _note_sent(self, now_ns: int, v_cmd: np.ndarray) -> None:
        keep_ns = now_ns - int(self.cfg.command_delay_s * 1e9)
        # the newest command older than the delay stays: it is what flies at first
        older = [i for i, (t, _) in enumerate(self._sent) if t <= keep_ns]
        first = older[-1] if older else 0
        self._sent = [(t, v) for t, v in self._sent[first:] if t <= now_ns]
        self._sent.append((now_ns, v_cmd))

    def _in_flight(self, now_ns: int, v0: np.ndarray, delay_s: float
                   ) -> list[tuple[float, float, np.ndarray]]:
        """(from, to, velocity) over the next ``delay_s``: each command decided within
        the last ``command_delay_s`` acts that long after its decision, the one before
        them until then (the vehicle's own velocity before any), the newest until the end.
        Deciding many times a delay, a decision that assumed only the previous command
        flew chose a course that was safe only if its predecessor flew, and the next
        chose back: commands alternating between two courses every decision, the vehicle
        flying neither (the soak's rare collision)."""
        if not self.cfg.in_flight_commands:  # the previous command alone
            return [(0.0, delay_s, self._sent[-1][1] if self._sent else v0)]
        lag_ns = int(self.cfg.command_delay_s * 1e9)
        first, acting = v0, []
        for t, v in self._sent:
            if t > now_ns:
                continue  # a clock that stepped back
            if t <= now_ns - lag_ns:
                first = v
            else:
                acting.append(((t + lag_ns - now_ns) / 1e9, v))
        segments, start, v_now = [], 0.0, first
        for at_s, v in acting:
            end = min(at_s, delay_s)
            if end > start:
                segments.append((start, end, v_now))
                start = end
            v_now = v
        if delay_s > start:
            segments.append((start, delay_s, v_now))
        return segments

    def _clear_of_movers(self, now_ns: int, delay_s: float, t_commit: np.ndarray,
                         traj: np.ndarray, speed2: np.ndarray, ok: np.ndarray) -> np.ndarray:
        """Of the admissible candidates, those that keep the vehicle's radius plus
        ``MOVER_MARGIN_M`` from every mover where it will be: along the commit, the stop
        (timed as a constant deceleration), and a dwell of ``DWELL_S`` at the stop (a
        walker keeps walking into a vehicle that stopped in its way). With none, the ones
        that stay furthest from them."""
        a = self.a_max
        n_commit = len(t_commit)
        stop_s = np.minimum(speed2 / max(a * 0.5, 1e-6), 3.0)  # (C,)
        idx = np.flatnonzero(ok)
        t_brake = delay_s + COMMIT_S + stop_s[idx, None] * BRAKE_FRACTION[None, :]  # (c, B)
        t_dwell = t_brake[:, -1:] + np.arange(1, DWELL_SAMPLES + 1) * (DWELL_S / DWELL_SAMPLES)
        times = np.concatenate([np.broadcast_to(delay_s + t_commit, (len(idx), n_commit)),
                                t_brake, t_dwell], axis=1)  # (c, K + D)
        path = np.concatenate([traj[idx], np.repeat(traj[idx, -1:], DWELL_SAMPLES, 1)], 1)
        clear = self.memory.movers.clearance(path, now_ns + (times * 1e9).astype(np.int64))
        need = self.radius + MOVER_MARGIN_M
        out = np.zeros_like(ok)
        good = clear >= need
        if not good.any():  # nothing keeps clear: what stays furthest from them
            good = clear >= clear.max() - 1e-9
        out[idx[good]] = True
        return out

    def _way_out(self, pos: np.ndarray, traj: np.ndarray, v_cmd: np.ndarray) -> np.ndarray:
        """Per candidate, for a vehicle nearer a return than any plan allows: at a crawl,
        never nearer to any return than now, and ending further away. Measured to the
        returns themselves: at this range the field's 0.2 m cells cannot tell a move
        along a trunk from one into it."""
        ok = np.zeros(len(traj), bool)
        pts = self.memory.returns()
        d_pts = np.hypot(*(pts - pos).T)
        pts = pts[d_pts < WAY_OUT_RANGE_M]
        crawl = np.flatnonzero(np.hypot(v_cmd[:, 0], v_cmd[:, 1]) <= CREEP_M_S + 1e-9)
        if not len(pts) or not len(crawl):
            return ok
        d0 = float(d_pts.min())
        # the nearest return's squared distance, then its root: the figures of
        # np.linalg.norm, without a root per pair
        dx = traj[crawl, :, 0, None] - pts[None, None, :, 0]
        dy = traj[crawl, :, 1, None] - pts[None, None, :, 1]
        d_traj = np.sqrt((dx * dx + dy * dy).min(axis=2))
        ok[crawl] = (d_traj.min(axis=1) >= d0 - 1e-3) & (d_traj[:, -1] >= d0 + WAY_OUT_GAIN_M)
        return ok

    def _probe_clear(self, field: DistanceField, pos: np.ndarray, course: float) -> bool:
        s = np.linspace(0.0, PROBE_CLEAR_M, 8)
        pts = pos + np.stack([np.cos(course) * s, np.sin(course) * s], axis=1)
        return bool(field.at(pts).min() >= self.radius + self.cfg.safety_margin_m)

    def _seen(self, traj: np.ndarray) -> np.ndarray:
        """Per trajectory: every point lies where a remembered profile saw free space --
        in front of the bin's nearest return, and short of where a tilted beam met the
        ground. What a trunk hides is not known to be free: in a dense forest a trunk
        that a nearer one hid appears inside the stopping distance, and a stop planned
        through the hidden space is no stop at all.

        Beside a measuring lidar its view alone counts: the camera's is a lower bound
        from parallax, and with it trunks got through when the plane, pitched
        accelerating, saw short (forest-dense at 10 m/s: 15 of 50 episodes collided, none
        with the lidar's view alone); the camera's obstacles count all the same, through
        the field. The camera's view flies the vehicle once no lidar measures."""
        lidar = self.memory.lidar_profiles
        return _visible(traj, lidar if lidar else list(self.memory.profiles)).all(axis=1)

    def _free_along(self, field: DistanceField, pos: np.ndarray, courses: np.ndarray
                    ) -> np.ndarray:
        """How far a disc of the vehicle's radius + margin travels along each course."""
        s = LOOK_S_M
        x = pos[0] + np.cos(courses)[:, None] * s[None, :]
        y = pos[1] + np.sin(courses)[:, None] * s[None, :]
        blocked = field.at_xy(x, y) < self.radius + self.cfg.safety_margin_m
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


def _visible(traj: np.ndarray, profiles: Sequence[Profile]) -> np.ndarray:
    """Per trajectory point: inside what one of ``profiles`` saw free (the newest first)."""
    visible = np.zeros(traj.shape[0] * traj.shape[1], bool)
    todo = np.arange(visible.size)  # the points no profile has seen free yet
    x, y = traj[..., 0].ravel(), traj[..., 1].ravel()
    for n, p in enumerate(reversed(profiles)):
        if not len(todo):
            break
        tx, ty = (x, y) if n == 0 else (x[todo], y[todo])
        rx, ry = tx - p.origin_xy[0], ty - p.origin_xy[1]
        b = polar_bin(np.arctan2(ry, rx) - p.yaw_rad, p.seen_m.size)
        seen = np.hypot(rx, ry) <= p.seen_m[b]
        visible[todo[seen]] = True
        todo = todo[~seen]
    return visible.reshape(traj.shape[:2])
