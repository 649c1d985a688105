"""The baselines behave as their firmware documents, on small scenes.

A point vehicle follows each command with a first-order lag (the velocity loop); a 2-D
lidar sees circles (poles) and segments (walls) at 10 Hz; the planner decides at 30 Hz
through :class:`PlannerCore`, as in flight.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pytest

from foam_common.config import PLANNER_PRESETS, load_config
from foam_common.messages import Goal, SectorOccupancy, VehicleState
from services.planner.bendyruler import ARDUPILOT_PARAMS, BendyRuler, ObjectDatabase
from services.planner.core import PlannerCore
from services.planner.obstacle_distance import UINT16_MAX, obstacle_distance
from services.planner.px4_cp import (
    PX4_PARAMS,
    RANGE_STREAM_TIMEOUT_S,
    CollisionPrevention,
    PositionMode,
)
from services.planner.vfh import VFH_PARAMS, VfhPlus

BINS = 360
FOV = math.radians(90)
M = 9
DT = 1 / 30
TAU_S = 0.4  # the velocity loop
RADIUS_M = 0.3  # the vehicle


@dataclass
class Scene:
    poles: list[tuple[float, float, float]] = field(default_factory=list)  # x, y, radius
    walls: list[tuple[float, float, float, float]] = field(default_factory=list)  # x0 y0 x1 y1

    def scan(self, pos: np.ndarray, yaw_rad: float = 0.0) -> np.ndarray:
        """Nearest return per degree (body FLU), +inf: none within 40 m."""
        b = -math.pi + (np.arange(BINS) + 0.5) * (2 * math.pi / BINS) + yaw_rad
        d = np.stack([np.cos(b), np.sin(b)], axis=1)
        r = np.full(BINS, np.inf)
        for x, y, rad in self.poles:
            c = np.array([x, y]) - pos
            along = d @ c
            perp2 = float(c @ c) - along ** 2
            hit = (along > 0) & (perp2 < rad * rad)
            r = np.where(hit, np.minimum(r, along - np.sqrt(np.maximum(rad * rad - perp2, 0))),
                         r)
        for x0, y0, x1, y1 in self.walls:
            a, e = np.array([x0, y0]) - pos, np.array([x1 - x0, y1 - y0])
            den = d[:, 0] * e[1] - d[:, 1] * e[0]
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (a[0] * e[1] - a[1] * e[0]) / den
                s = (a[0] * d[:, 1] - a[1] * d[:, 0]) / den
            hit = (np.abs(den) > 1e-9) & (t > 0) & (s >= 0) & (s <= 1)
            r = np.where(hit, np.minimum(r, t), r)
        return np.where(r <= 40.0, r, np.inf)

    def clearance(self, pos: np.ndarray) -> float:
        """Distance from the vehicle's body to the nearest obstacle."""
        out = math.inf
        for x, y, rad in self.poles:
            out = min(out, math.hypot(pos[0] - x, pos[1] - y) - rad)
        for x0, y0, x1, y1 in self.walls:
            a, b = np.array([x0, y0]), np.array([x1, y1])
            t = float(np.clip((pos - a) @ (b - a) / float((b - a) @ (b - a)), 0, 1))
            out = min(out, float(np.hypot(*(pos - (a + t * (b - a))))))
        return out - RADIUS_M


@dataclass
class Flight:
    track: np.ndarray  # (N, 2)
    speeds: np.ndarray  # (N,)
    clearance_m: float
    arrived: bool


def fly(preset: str, scene: Scene, goal=(30.0, 0.0), speed=4.5, seconds=40.0,
        scans_until_s: float = math.inf) -> Flight:
    cfg = load_config(overrides=list(PLANNER_PRESETS[preset]), env={})
    core = PlannerCore(cfg.planner, M, FOV)
    t0 = 10_000_000_000
    start = np.zeros(2)
    core.set_goal(Goal(t0, 1, (*goal, 2.0), speed, 1.0, (0.0, 0.0, 2.0)), None)
    pos, vel, yaw = start.copy(), np.zeros(2), 0.0
    track, speeds, clear = [], [], math.inf
    lidar = None
    for i in range(int(seconds / DT)):
        now = t0 + round(i * DT * 1e9)
        if i % 3 == 0 and i * DT < scans_until_s:
            lidar = SectorOccupancy(now, i, "lidar", FOV, (0.0,) * M, (False,) * M, (0,) * M,
                                    (math.inf,) * M, (math.inf,) * M,
                                    polar_range_m=scene.scan(pos, yaw).astype(np.float32),
                                    polar_seen_m=np.full(BINS, np.inf, np.float32))
        state = VehicleState(now, i, (*pos, 2.0), (*vel, 0.0), 0.0, 0.0, yaw, 0.0, True,
                             "OFFBOARD")
        out = core.step(now, state, None, lidar)
        if out.command is not None:
            c = out.command
            v_cmd = c.speed_m_s * np.array([math.cos(c.course_rad), math.sin(c.course_rad)])
            if c.hold:
                v_cmd = np.zeros(2)
            yaw = c.yaw_rad
        else:
            v_cmd = np.zeros(2)  # silence: the autopilot's failsafe holds
        vel = vel + (v_cmd - vel) * (1 - math.exp(-DT / TAU_S))
        pos = pos + vel * DT
        track.append(pos.copy())
        speeds.append(float(np.hypot(*vel)))
        clear = min(clear, scene.clearance(pos))
        if np.hypot(*(pos - np.array(goal))) < 1.0:
            return Flight(np.array(track), np.array(speeds), clear, True)
    return Flight(np.array(track), np.array(speeds), clear, False)


# ------------------------------------------------------------------ PX4 Collision Prevention


@pytest.mark.parametrize("preset", ["px4-cp", "px4-cp-forest"])
def test_px4_cp_stops_cp_dist_short_of_a_wall_and_does_not_creep_towards_it(preset):
    params = PX4_PARAMS["firmware" if preset == "px4-cp" else "forest"]
    wall = Scene(walls=[(12.0, -20.0, 12.0, 20.0)])
    f = fly(preset, wall, goal=(30.0, 0.0), seconds=30.0)
    assert not f.arrived
    assert f.track[:, 0].max() <= 12.0 - params.CP_DIST + 0.05  # the lidar's centre
    # held off: it bobs, and slides along the wall where CP_GUIDE_ANG lets it, but does
    # not creep closer in the second quarter of a minute than in the first
    half = len(f.track) // 2
    assert f.track[half:, 0].max() <= f.track[:half, 0].max() + 0.05
    assert f.clearance_m > 0


def test_px4_cp_slides_along_a_wall_within_its_guidance_angle():
    # the goal lies 20 deg into a wall the vehicle flies along: CP turns the setpoint away
    # (CP_GUIDE_ANG 30 deg) and keeps the part along the wall
    wall = Scene(walls=[(-5.0, 2.0, 60.0, 2.0)])
    goal = (30.0 * math.cos(math.radians(20)), 30.0 * math.sin(math.radians(20)))
    f = fly("px4-cp", wall, goal=goal, seconds=20.0)
    assert f.track[:, 0].max() > 20.0  # it moved on along the wall
    assert f.track[:, 1].max() <= 2.0 - PX4_PARAMS["firmware"].CP_DIST + 0.05
    assert f.clearance_m > 0


def test_px4_cp_does_not_move_without_fresh_data():
    cp = CollisionPrevention(PX4_PARAMS["firmware"])
    cp.vel_manual = 4.5
    mode = PositionMode(cp)
    free = obstacle_distance(np.full(BINS, np.inf), 10)
    cp.add_obstacle_distance(0.0, 0.0, free, 20, 4000)
    mode.step(0.0, 0.0, np.array([1.0, 0.0]), np.zeros(2))
    for k in range(1, 16):  # 0.3 s with data: it accelerates
        mode.step(k * 0.02, 0.0, np.array([1.0, 0.0]), mode.velocity_sp)
    assert mode.velocity_sp[0] > 0.1
    t = 0.3
    while t < 0.3 + RANGE_STREAM_TIMEOUT_S + 3.0:  # no more data, stick still held
        t += 0.02
        mode.step(t, 0.0, np.array([1.0, 0.0]), mode.velocity_sp)
    assert np.hypot(*mode.velocity_sp) < 0.05
    # the setpoint CP lets through without data is nothing at all
    assert np.all(cp.modify_setpoint(t, 0.0, np.array([6.0, 0.0]), np.zeros(2)) == 0)
    assert cp.data_lost_since_s is not None


def test_px4_cp_never_moves_into_a_bin_without_data():
    cp = CollisionPrevention(PX4_PARAMS["firmware"])
    cp.vel_manual = 4.5
    d = obstacle_distance(np.full(BINS, np.inf), 10)
    guide = int(PX4_PARAMS["firmware"].CP_GUIDE_ANG // 10)
    d[:guide + 1] = d[-guide:] = UINT16_MAX  # no data ahead, as far as CP may turn
    cp.add_obstacle_distance(0.0, 0.0, d, 20, 4000)
    a = cp.modify_setpoint(0.05, 0.0, np.array([6.0, 0.0]), np.zeros(2))
    assert a[0] <= 1e-9


# ------------------------------------------------------------------ BendyRuler


@pytest.mark.parametrize("preset", ["ardupilot-bendyruler", "ardupilot-bendyruler-forest"])
@pytest.mark.parametrize("offset_m", [0.0, 0.4, -0.4])
def test_bendyruler_flies_round_a_pole_to_the_goal(preset, offset_m):
    f = fly(preset, Scene(poles=[(15.0, offset_m, 0.2)]))
    assert f.arrived and f.clearance_m > 0


def test_bendyruler_keeps_its_side_of_an_obstacle():
    # a wall across the way, the goal straight behind its middle: once it bends to one
    # side it stays on that side until it has passed (resist-change)
    f = fly("ardupilot-bendyruler-forest", Scene(walls=[(12.0, -4.0, 12.0, 4.0)]))
    assert f.arrived and f.clearance_m > 0
    before = f.track[f.track[:, 0] < 12.0, 1]
    side = np.sign(before[np.abs(before) > 0.5][0])
    assert np.all(np.sign(before[np.abs(before) > 0.5]) == side)


def test_bendyruler_goes_through_a_gap_wider_than_twice_its_margin():
    # the database makes each return a disc of d tan(OA_DB_BEAM_WIDTH): at 10 m the gap's
    # edges grow by 0.87 m, so the gap is 2 m wider than twice the margin
    margin = ARDUPILOT_PARAMS["forest"].OA_MARGIN_MAX
    half_gap = margin + 1.0
    scene = Scene(walls=[(10.0, half_gap, 10.0, 30.0), (10.0, -30.0, 10.0, -half_gap)])
    f = fly("ardupilot-bendyruler-forest", scene)
    assert f.arrived and f.clearance_m > 0
    crossing = f.track[np.argmin(np.abs(f.track[:, 0] - 10.0)), 1]
    assert abs(crossing) < half_gap


def test_bendyruler_never_flies_away_from_a_reachable_goal():
    rng = np.random.default_rng(3)
    poles = [(float(x), float(y), 0.2) for x, y in
             zip(rng.uniform(6, 26, 25), rng.uniform(-8, 8, 25), strict=True)
             if math.hypot(x - 30, y) > 2]
    f = fly("ardupilot-bendyruler-forest", Scene(poles=poles), seconds=60.0)
    dist = np.hypot(f.track[:, 0] - 30.0, f.track[:, 1])
    assert f.arrived and f.clearance_m > 0
    assert dist.max() <= 30.0 + 1.0  # never further from the goal than it started


def test_bendyruler_with_a_margin_nothing_clears_shortens_the_step_by_the_deficit():
    # the firmware's 5 m margin in a ring of poles 6 m round: no bearing clears it, and
    # BendyRuler flies the bearing with the most margin, a step shortened by the deficit
    p = ARDUPILOT_PARAMS["firmware"]
    db = ObjectDatabase(p)
    db.pos = np.array([[6 * math.cos(a), 6 * math.sin(a)]
                       for a in np.radians(np.arange(0, 360, 20))])
    db.radius, db.stamp_s = np.full(len(db.pos), 0.2), np.zeros(len(db.pos))
    ruler = BendyRuler(p)
    dest, active = ruler.update(db, np.zeros(2), np.array([30.0, 0.0]), np.zeros(2), 0.0)
    step = float(np.hypot(*dest))
    best = max(db.margin(np.zeros(2), np.array([p.OA_BR_LOOKAHEAD / 2 * math.cos(b),
                                                p.OA_BR_LOOKAHEAD / 2 * math.sin(b)]))
               for b in np.radians(np.arange(-170, 171, 5)))
    assert active and best < p.OA_MARGIN_MAX
    assert step == pytest.approx(p.OA_BR_LOOKAHEAD / 2 + min(best, 0.0), abs=1e-6)
    assert ruler.current_lookahead_m < p.OA_BR_LOOKAHEAD / 2 + 1e-9  # shrinking, at its floor


def test_bendyruler_probes_in_increasing_deviation_and_takes_the_first_that_passes():
    p = ARDUPILOT_PARAMS["forest"]
    db = ObjectDatabase(p)
    db.pos, db.radius, db.stamp_s = np.array([[3.0, 0.0]]), np.array([0.3]), np.zeros(1)
    ruler = BendyRuler(p)
    dest, active = ruler.update(db, np.zeros(2), np.array([30.0, 0.0]), np.zeros(2), 0.0)
    bearing = round(math.degrees(math.atan2(dest[1], dest[0])))
    step = p.OA_BR_LOOKAHEAD / 2  # the look-ahead starts at its floor
    order = [0] + [s * i for i in range(5, 175, 5) for s in (1, -1)]  # left (+) first
    passing = [b for b in order if db.margin(np.zeros(2), step * np.array(
        [math.cos(math.radians(b)), math.sin(math.radians(b))])) > p.OA_MARGIN_MAX]
    assert active and bearing == passing[0] and passing[0] > 0


# ------------------------------------------------------------------ VFH+


def test_vfh_plus_passes_a_pole_with_the_forest_parameters():
    f = fly("vfh-plus-forest", Scene(poles=[(15.0, 0.0, 0.2)]))
    assert f.arrived and f.clearance_m > 0


def test_vfh_plus_stops_when_every_direction_is_blocked():
    v = VfhPlus(VFH_PARAMS["forest"])
    ring = Scene(poles=[(3 * math.cos(a), 3 * math.sin(a), 0.6)
                        for a in np.radians(np.arange(0, 360, 15))])
    for _ in range(10):
        c = v.step(np.zeros(2), np.zeros(2), 0.0, np.array([30.0, 0.0]), 4.5,
                   ring.scan(np.zeros(2)), 40.0)
    assert c.speed_m_s == 0.0


def test_vfh_plus_picks_the_valley_nearest_the_target_in_a_wide_opening():
    v = VfhPlus(VFH_PARAMS["forest"])
    wall = Scene(walls=[(4.0, -1.0, 4.0, 20.0)])  # blocks ahead and to the left
    for _ in range(10):
        c = v.step(np.zeros(2), np.zeros(2), 0.0, np.array([30.0, 0.0]), 4.5,
                   wall.scan(np.zeros(2)), 40.0)
    # a wide valley on the right: its candidate s_max / 2 sectors inside the border
    assert -math.radians(90) < c.course_rad < -math.radians(10)
    assert c.speed_m_s > 0


def test_vfh_plus_keeps_its_grid_when_the_vehicle_jumps_past_it():
    # a vehicle far from where the grid began (a town's start, an estimate's glitch): the
    # scrolled grid keeps what still overlaps, or nothing, and goes on
    v = VfhPlus(VFH_PARAMS["paper"])
    pole = Scene(poles=[(-9.0, 0.3, 0.2)])
    # 10 m: between one and two grid widths (7.3 m) back, where the scroll's slices met
    for pos in (np.array([0.0, 0.0]), np.array([-10.0, 0.0]), np.array([-10.2, 0.0])):
        c = v.step(pos, np.zeros(2), 0.0, np.array([10.0, 0.0]), 4.5, pole.scan(pos), 40.0)
    assert math.isfinite(c.course_rad)
    assert v.grid.c.max() > 0  # the pole's cells after the jump
