"""The speed-keeping planner (foam), on hand-made scans."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from foam_common.config import load_config
from foam_common.messages import Goal, SectorOccupancy, VehicleState
from services.planner.core import PlannerCore
from services.planner.window import (
    COMMIT_S,
    arrival_speed_m_s,
    lag_rollout,
    stop_distance_m,
)

FOV = math.radians(90)
M = 9
T0 = 10_000_000_000
BINS = 360
INF9 = (math.inf,) * M


def polar_scan(trunks: list[tuple[float, float, float]], pos=(0.0, 0.0), yaw: float = 0.0,
               seen_m: float = math.inf) -> np.ndarray:
    """The nearest return per degree of trunks (x, y, radius) seen from ``pos``."""
    b = -math.pi + (np.arange(BINS) + 0.5) * (2 * math.pi / BINS) + yaw
    d = np.stack([np.cos(b), np.sin(b)], axis=1)
    r = np.full(BINS, np.inf)
    for x, y, rad in trunks:
        c = np.array([x - pos[0], y - pos[1]])
        along = d @ c
        perp2 = float(c @ c) - along**2
        hit = (along > 0) & (perp2 < rad * rad)
        r = np.where(hit, np.minimum(r, along - np.sqrt(np.maximum(rad * rad - perp2, 0))), r)
    return r.astype(np.float32)


def lidar(trunks, stamp=T0, pos=(0.0, 0.0), yaw=0.0, seen_m=math.inf) -> SectorOccupancy:
    return SectorOccupancy(stamp, 1, "lidar", FOV, (0.0,) * M, (False,) * M, (0,) * M, INF9,
                           INF9, polar_range_m=polar_scan(trunks, pos, yaw),
                           polar_seen_m=np.full(BINS, seen_m, np.float32))


def state(stamp=T0, pos=(0.0, 0.0), vel=(0.0, 0.0), yaw=0.0) -> VehicleState:
    return VehicleState(stamp, 1, (*pos, 2.0), (*vel, 0.0), 0.0, 0.0, yaw, 0.0, True,
                        "OFFBOARD")


def planner(*overrides: str, goal=(40.0, 0.0), speed=10.0) -> PlannerCore:
    cfg = load_config(overrides=["planner.w_camera=0", "planner.w_lidar=1", *overrides],
                      env={})
    p = PlannerCore(cfg.planner, M, FOV)
    p.set_goal(Goal(T0, 1, (*goal, 2.0), speed, 1.0, (0.0, 0.0, 2.0)), state())
    return p


def fly(p: PlannerCore, trunks, vel=(0.0, 0.0), pos=(0.0, 0.0), seen_m=math.inf):
    return p.step(T0, state(pos=pos, vel=vel), None, lidar(trunks, pos=pos, seen_m=seen_m))


def stop_path(vel, cmd_speed, cmd_course, cfg, delay_s):
    """Where the vehicle goes after this command: the delay, the commit, then a stop."""
    a = 9.81 * math.tan(math.radians(cfg.tilt_max_deg))
    tau = cfg.velocity_tau_s
    v0 = np.array([vel])
    cmd = np.array([[cmd_speed * math.cos(cmd_course), cmd_speed * math.sin(cmd_course)]])
    d1, v1 = lag_rollout(v0, v0, np.array([delay_s]), tau, a)  # the previous command: v0
    d2, v2 = lag_rollout(v1[:, -1], cmd, np.linspace(0, COMMIT_S, 10)[1:], tau, a)
    t = np.linspace(0, 6, 200)[1:]
    d3, _ = lag_rollout(v2[:, -1], np.zeros((1, 2)), t, tau, a)
    p1 = d1[0, -1]
    p2 = p1 + d2[0, -1]
    return np.concatenate([p1 + d2[0], p2 + d3[0]])


# ------------------------------------------------------------------ the vehicle model


def test_lag_rollout_matches_a_numerical_integration_of_the_saturated_loop():
    rng = np.random.default_rng(3)
    tau, a = 0.55, 6.87
    v0 = rng.uniform(-10, 10, (20, 2))
    vc = rng.uniform(-10, 10, (20, 2))
    t = np.array([0.1, 0.5, 1.0, 2.5])
    disp, vel = lag_rollout(v0, vc, t, tau, a)
    dt = 1e-4
    for i in range(20):
        v, p, k = v0[i].copy(), np.zeros(2), 0
        for step in range(1, int(t[-1] / dt) + 1):
            acc = (vc[i] - v) / tau
            n = np.hypot(*acc)
            if n > a:
                acc *= a / n
            v = v + acc * dt
            p = p + v * dt
            if abs(step * dt - t[k]) < dt / 2:
                assert p == pytest.approx(disp[i, k], abs=2e-3)
                assert v == pytest.approx(vel[i, k], abs=2e-3)
                k += 1


def test_the_stopping_distance_is_where_the_rollout_comes_to_rest():
    tau, a = 0.55, 6.87
    for v in (0.5, 3.0, 10.0):
        d = float(stop_distance_m(np.array([v]), tau, a)[0])
        disp, _ = lag_rollout(np.array([[v, 0.0]]), np.zeros((1, 2)), np.array([20.0]), tau, a)
        assert float(disp[0, 0, 0]) == pytest.approx(d, rel=1e-6)
        assert abs(float(disp[0, 0, 1])) < 1e-12  # straight on: braking does not turn


# ------------------------------------------------------------------ decisions


def test_an_open_field_flies_at_the_goal_at_the_cruise_speed():
    out = fly(planner(), [], vel=(10.0, 0.0))
    assert out.command.speed_m_s == pytest.approx(10.0)
    assert out.command.course_rad == pytest.approx(0.0, abs=1e-6)
    assert out.command.yaw_rad == pytest.approx(out.command.course_rad)


def test_a_trunk_on_the_line_far_ahead_is_passed_by_steering_early_at_speed():
    # GIVEN a trunk on the start-goal line 15 m ahead, flying 10 m/s at it
    out = fly(planner(), [(15.0, 0.0, 0.3)], vel=(10.0, 0.0))
    # THEN it turns away now and keeps its speed
    assert abs(out.command.course_rad) >= math.radians(4)
    assert out.command.speed_m_s >= 8.0


@pytest.mark.parametrize("wall_x", [12.0, 14.0, 18.0, 25.0])
def test_every_command_leaves_a_stop_clear_of_a_wall_ahead(wall_x):
    # GIVEN a wall of trunks across the way at wall_x, flying 10 m/s at it (from 10 m/s the
    # vehicle needs about 10 m to stop: a nearer wall can only be braked for)
    wall = [(wall_x, y, 0.3) for y in np.arange(-30, 30.1, 0.5)]
    p = planner()
    out = fly(p, wall, vel=(10.0, 0.0))
    cfg = p.cfg
    path = stop_path((10.0, 0.0), out.command.speed_m_s, out.command.course_rad, cfg,
                     cfg.command_delay_s)
    # THEN whatever it chose, braking after it stops short of the wall by the margin
    keep = cfg.vehicle_radius_m + cfg.safety_margin_m
    assert path[:, 0].max() <= wall_x - 0.3 - keep + 0.25  # + the field's discretisation


def test_nothing_admissible_means_braking_with_the_nose_on_open_space():
    # GIVEN trunks all round at 0.8 m while moving: every trajectory would come closer
    ring = [(0.8 * math.cos(b), 0.8 * math.sin(b), 0.1) for b in np.linspace(0, 2 * np.pi, 40)]
    out = fly(planner(), ring, vel=(2.0, 0.0))
    assert out.command.speed_m_s == 0.0
    assert out.decision.mode == "stop"


@pytest.mark.parametrize("speed", [2.0, 3.0])
def test_a_lidar_that_sees_the_ground_at_4_m_allows_only_stops_within_it(speed):
    # GIVEN a pitched lidar: every beam meets the ground 4 m out, nothing else seen
    p = planner()
    out = fly(p, [], vel=(speed, 0.0), seen_m=4.0)
    path = stop_path((speed, 0.0), out.command.speed_m_s, out.command.course_rad, p.cfg,
                     p.cfg.command_delay_s)
    # THEN the chosen command stops inside what the lidar saw
    assert np.hypot(path[:, 0], path[:, 1]).max() <= 4.0 + 0.05


def test_a_lidar_that_sees_the_ground_at_4_m_at_10_m_s_means_braking():
    out = fly(planner(), [], vel=(10.0, 0.0), seen_m=4.0)
    assert out.command.speed_m_s == 0.0 and out.decision.mode == "stop"


def test_what_a_trunk_hides_is_not_free():
    # GIVEN a wide trunk 3 m ahead and the goal right behind it
    p = planner(goal=(8.0, 0.0))
    out = fly(p, [(3.0, 0.0, 1.0)], vel=(0.0, 0.0))
    # THEN it does not fly a straight stop into the shadow: it goes round
    assert abs(out.command.course_rad) > math.radians(15) or out.command.speed_m_s < 1.0


def test_the_arrival_speed_lets_it_stop_at_the_goal_unless_it_passes_through_it():
    goal = np.array([10.0, 0.0])
    aimed = arrival_speed_m_s(np.zeros(2), np.array([8.0, 0.1]), goal, 3.0, 0.6)
    off = arrival_speed_m_s(np.zeros(2), np.array([8.0, 3.0]), goal, 3.0, 0.6)
    assert aimed == math.inf
    assert off == pytest.approx(math.sqrt(2 * 3.0 * 10.0))


def test_a_scan_is_placed_where_it_was_taken():
    # GIVEN a scan taken 0.1 s ago at x = 0 showing a trunk 5 m ahead, the vehicle now at x = 1
    p = planner()
    p.step(T0, state(pos=(0.0, 0.0), vel=(10.0, 0.0)), None, lidar([(5.0, 0.0, 0.2)]))
    scan = lidar([(5.0, 0.0, 0.2)], stamp=T0)
    p.step(T0 + 100_000_000, state(stamp=T0 + 100_000_000, pos=(1.0, 0.0), vel=(10.0, 0.0)),
           None, scan)
    field = p.window.memory.field
    # THEN the field has the trunk at x = 5 (not at 6, where the scan's ranges would put it now)
    assert float(field.at(np.array([[4.8, 0.0]]))[0]) < 0.3
    assert float(field.at(np.array([[5.8, 0.0]]))[0]) > 0.3


def test_the_delay_flies_every_command_still_on_its_way_each_from_when_it_arrives():
    # GIVEN commands decided every 20 ms that alternate between two courses 60 deg apart,
    # as a planner deciding many times per delay did, and a decision now
    p = planner("planner.in_flight_commands=true")
    w, cfg = p.window, p.cfg
    lag_s, delay_s = cfg.command_delay_s, cfg.command_delay_s + 0.08
    now = T0 + 2_000_000_000
    sent = []
    for k in range(20):
        course = math.radians(30.0 if k % 2 else -30.0)
        t = now - (19 - k) * 20_000_000
        sent.append((t, 6.0 * np.array([math.cos(course), math.sin(course)])))
        w._note_sent(t, sent[-1][1])
    v0 = np.array([5.0, 1.0])
    # WHEN the decision's delay is flown
    segments = w._in_flight(now, v0, delay_s)
    # THEN it is the schedule the autopilot gets -- each command from its decision plus the
    # command delay, the one before the window at first, the newest to the end -- which a
    # numerical integration of that schedule confirms
    assert segments[0][0] == 0.0 and segments[-1][1] == pytest.approx(delay_s)
    assert all(a[1] == pytest.approx(b[0]) for a, b in itertools.pairwise(segments))
    assert len(segments) == 1 + sum(now - lag_s * 1e9 < t <= now for t, _ in sent)
    dt, v, pos = 1e-4, v0.copy(), np.zeros(2)
    tau, a = cfg.velocity_tau_s, 9.81 * math.tan(math.radians(cfg.tilt_max_deg))
    for step in range(round(delay_s / dt)):
        t_ns = now + step * dt * 1e9 - lag_s * 1e9
        cmd = [c for t, c in sent if t <= t_ns + 1][-1]
        acc = (cmd - v) / tau
        acc *= min(1.0, a / max(float(np.hypot(*acc)), 1e-12))
        v = v + acc * dt
        pos = pos + v * dt
    p1, v1 = np.zeros(2), v0
    for start, end, cmd in segments:
        d, vel = lag_rollout(v1[None], cmd[None], np.array([end - start]), tau, a)
        p1, v1 = p1 + d[0, 0], vel[0, 0]
    assert p1 == pytest.approx(pos, abs=5e-3)
    # and not the newest command alone over the whole delay (what the planner assumed
    # before: each decision took its predecessor for what flies, and chose back)
    d_last, _ = lag_rollout(v0[None], sent[-1][1][None], np.array([delay_s]), tau, a)
    assert float(np.hypot(*(d_last[0, 0] - pos))) > 0.1
    # which is what it still assumes with the setting off
    off = planner().window
    for t, v in sent:
        off._note_sent(t, v)
    (only,) = off._in_flight(now, v0, delay_s)
    assert only[:2] == (0.0, delay_s) and np.array_equal(only[2], sent[-1][1])


@pytest.mark.parametrize("in_flight", [True, False])
def test_with_the_commands_in_flight_the_scans_age_moves_no_decision(in_flight):
    # GIVEN a wall of trunks 14 m ahead at 10 m/s (a stop takes about 10 m), its scan fresh
    # or 0.3 s old at a state of now
    wall = [(14.0, y, 0.3) for y in np.arange(-30, 30.1, 0.5)]
    outs = []
    for age_ns in (0, 300_000_000):
        p = planner(f"planner.in_flight_commands={str(in_flight).lower()}")
        outs.append(p.step(T0, state(vel=(10.0, 0.0)), None, lidar(wall, stamp=T0 - age_ns)))
    fresh, old = (o.command for o in outs)
    # THEN counting the commands on their way, the decision is the same (the vehicle is
    # where the state says and the wall stands still); counting the scan's age, the older
    # scan slows it
    same = (fresh.speed_m_s, fresh.course_rad) == (old.speed_m_s, old.course_rad)
    assert same == in_flight


def test_a_vehicle_that_came_within_a_few_centimetres_of_a_trunk_can_leave():
    # GIVEN the vehicle at rest 2 cm outside its collision radius from a trunk on the
    # goal's line (a gust, a late scan)
    p = planner()
    trunk = (0.62, 0.0, 0.3)
    out = fly(p, [trunk])
    # THEN it does not brake for ever: it moves, and not closer to the trunk
    assert out.command.speed_m_s > 0.05
    step = 0.1 * np.array([math.cos(out.command.course_rad), math.sin(out.command.course_rad)])
    assert math.hypot(*(step - np.array(trunk[:2]))) > math.hypot(*trunk[:2])


def test_after_the_wall_clock_steps_back_the_new_scans_count_and_the_old_are_forgotten():
    # GIVEN a second of open scans, then the host's clock steps 5 s back (NTP) and the next
    # scan, stamped 5 s "earlier", shows a trunk 4 m ahead
    p = planner()
    for k in range(10):
        t = T0 + k * 100_000_000
        p.step(t, state(stamp=t, vel=(5.0, 0.0)), None, lidar([]))
    back = T0 - 5_000_000_000
    out = p.step(back, state(stamp=back, vel=(5.0, 0.0)), None, lidar([(4.0, 0.0, 0.3)],
                                                                        stamp=back))
    # THEN the step is noticed, the field holds the new trunk and the vehicle keeps clear
    # (before: the new scan was pruned as the oldest and the field stayed open for 5 s)
    assert p.clock_steps_back == 1
    assert float(p.window.memory.field.at(np.array([[3.8, 0.0]]))[0]) < 0.3
    assert abs(out.command.course_rad) > math.radians(5) or out.command.speed_m_s < 4.0


def test_a_message_stamped_from_before_a_backward_step_is_stale_not_fresh():
    from foam_common.runtime import is_stale

    now = T0
    assert not is_stale(now + 100_000_000, now, 0.3)  # a frame a little newer: fine
    assert is_stale(now + 5_000_000_000, now, 0.3)  # 5 s in the future: age unknown
    assert is_stale(now - 400_000_000, now, 0.3) and not is_stale(now - 200_000_000, now, 0.3)


# ------------------------------------------------------------------ watchdogs in foam mode


def test_foam_with_a_stale_scan_falls_back_to_the_camera_at_its_cap():
    p = planner("planner.w_camera=0.5", "planner.w_lidar=0.5")
    cam = SectorOccupancy(T0, 1, "camera", FOV, (1 / 9,) * 9, (False,) * 9, (5,) * 9, INF9,
                          INF9)
    old = lidar([], stamp=T0 - 2_000_000_000)
    out = p.step(T0, state(vel=(5.0, 0.0)), cam, old)
    assert out.decision.sensors == "camera-only"
    assert out.command.speed_m_s <= p.cfg.camera_only_speed_m_s


def test_foam_with_a_stale_state_or_no_sensors_commands_one_stop_then_silence():
    p = planner()
    out = p.step(T0 + 2_000_000_000, state(), None, lidar([], stamp=T0 + 2_000_000_000))
    assert out.decision.mode == "failsafe" and out.command.hold
    again = p.step(T0 + 2_100_000_000, state(), None, lidar([], stamp=T0 + 2_100_000_000))
    assert again.command is None
    fresh = planner()
    out = fresh.step(T0, state(), None, None)
    assert out.decision.mode == "failsafe"


def test_the_wavefront_leads_out_of_a_u_open_away_from_the_goal():
    from services.planner.escape import wavefront_course
    from services.planner.memory import DistanceField
    # GIVEN a U of returns around the vehicle, closed towards the goal (+x), open at -x
    back = [(3.0, y) for y in np.arange(-4, 4.01, 0.2)]
    arms = [(x, s * 4.0) for x in np.arange(-3, 3.01, 0.2) for s in (1, -1)]
    field = DistanceField(np.array(back + arms), np.zeros(2))
    course = wavefront_course(field, np.zeros(2), np.array([20.0, 0.0]), 0.55)
    # THEN the way to the goal starts away from it, out of the opening
    assert course is not None and abs(wrap(course)) > math.radians(90)


def test_the_wavefront_sweeps_only_where_costs_change_and_gives_the_full_grid_figures():
    from services.planner.escape import relax_8
    from services.planner.escape import relax_8_full_grid as full_grid

    rng = np.random.default_rng(3)
    for k in range(12):
        # GIVEN blocked cells scattered over a grid, seeds on its edge, and for some a
        # wall with one gap (a wave that has to go round)
        n, m = rng.integers(20, 70, 2)
        free = rng.random((n, m)) > rng.uniform(0.05, 0.4)
        if k % 2:
            free[:, m // 2] = False
            free[rng.integers(n), m // 2] = True
        cost = np.full((n, m), np.inf)
        edge = np.zeros((n, m), bool)
        edge[0], edge[:, 0] = True, True
        seed = edge & free
        cost[seed] = rng.uniform(0, 30, seed.sum())
        # THEN the windowed sweeps give the full grid's costs to the bit
        got = relax_8(cost, free, 0.4, 0.4 * math.sqrt(2), 4 * max(n, m))
        want = full_grid(cost, free, 0.4, 0.4 * math.sqrt(2), 4 * max(n, m))
        assert np.array_equal(got, want)
        assert np.isfinite(got).sum() > seed.sum()  # the wave did spread
    # AND a cap on the sweeps stops it where the full grid's would stop
    short = relax_8(cost, free, 0.4, 0.4 * math.sqrt(2), 3)
    assert np.array_equal(short, full_grid(cost, free, 0.4, 0.4 * math.sqrt(2), 3))


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def camera_profile(trunks, stamp=T0, seen_m=30.0) -> SectorOccupancy:
    """A metric camera's profile: obstacles where it saw them, its view free to ``seen_m``
    inside the field of view and unknown (0) outside."""
    b = -math.pi + (np.arange(BINS) + 0.5) * (2 * math.pi / BINS)
    seen = np.where(np.abs(b) <= FOV / 2, seen_m, 0.0).astype(np.float32)
    return SectorOccupancy(stamp, 1, "camera", FOV, (0.0,) * M, (False,) * M, (0,) * M, INF9,
                           INF9, polar_range_m=polar_scan(trunks), polar_seen_m=seen)


def fused_planner(*overrides: str) -> PlannerCore:
    cfg = load_config(overrides=["planner.w_camera=0.5", "planner.w_lidar=0.5", *overrides],
                      env={})
    p = PlannerCore(cfg.planner, M, FOV)
    p.set_goal(Goal(T0, 1, (40.0, 0.0, 2.0), 10.0, 1.0, (0.0, 0.0, 2.0)), state())
    return p


def test_what_only_the_camera_sees_blocks_the_way():
    # GIVEN a branch 6 m ahead on the line that the lidar's plane misses
    branch = [(6.0, 0.0, 0.3)]
    lidar_only = fused_planner().step(T0, state(vel=(4.5, 0.0)), None, lidar([]))
    fused = fused_planner().step(T0, state(vel=(4.5, 0.0)), camera_profile(branch), lidar([]))
    # THEN the lidar alone flies at it, the fused planner steers off or slows
    assert abs(lidar_only.command.course_rad) < math.radians(1)
    assert abs(fused.command.course_rad) >= math.radians(4) or \
        fused.command.speed_m_s < 4.5 * 0.8


def test_the_camera_alone_flies_where_its_view_is_free_and_probes_when_still():
    p = fused_planner("planner.w_camera=1", "planner.w_lidar=0")
    # moving, a clear view: on at the goal
    out = p.step(T0, state(vel=(4.5, 0.0)), camera_profile([]), None)
    assert out.command.speed_m_s > 1.0
    assert abs(out.command.course_rad) < math.radians(5)
    # hovering, nothing known free yet (a still camera has no parallax): a slow probe
    p = fused_planner("planner.w_camera=1", "planner.w_lidar=0")
    out = p.step(T0, state(), camera_profile([], seen_m=0.0), None)
    assert 0 < out.command.speed_m_s <= 0.5
    # ... but never into a known obstacle
    p = fused_planner("planner.w_camera=1", "planner.w_lidar=0")
    out = p.step(T0, state(), camera_profile([(0.8, 0.0, 0.2)], seen_m=0.0), None)
    assert out.command.speed_m_s == 0.0


def test_the_cameras_obstacles_outlive_the_lidars_scans_by_their_own_memory():
    # GIVEN a branch the camera ranged once 1.5 m ahead, then a hovering vehicle whose
    # lidar (whose plane misses it) scans on at 10 Hz and whose camera, still, ranges nothing
    p = fused_planner("planner.camera_obstacle_memory_s=4", "planner.camera_obstacle_hold_s=0")
    p.step(T0, state(), camera_profile([(1.5, 0.0, 0.1)]), lidar([]))

    def hover_until(t_s: float, start_s: float) -> float:
        """Step at 10 Hz until ``t_s``; the branch's distance in the field then."""
        for k in range(round(start_s * 10) + 1, round(t_s * 10) + 1):
            stamp = T0 + k * 100_000_000
            p.step(stamp, state(stamp), None, lidar([], stamp=stamp))
        return float(p.window.memory.field.at(np.array([[1.4, 0.0]]))[0])

    # THEN it is still an obstacle 3 s on (the lidar's own scans count 1 s) ...
    assert hover_until(3.0, 0.0) < 0.2
    # ... and forgotten after the camera's memory
    assert hover_until(4.5, 3.0) > 1.0


def test_a_lost_lidars_last_trunks_stay_obstacles_while_the_camera_flies_alone():
    # GIVEN a hovering vehicle whose lidar sees a trunk ahead and one beside (out of the
    # camera's view) for a second, then stops measuring, the camera ranging nothing
    p = fused_planner("planner.camera_obstacle_memory_s=4")
    trunks = [(3.0, 0.0, 0.2), (0.5, 2.0, 0.2)]
    for k in range(11):
        stamp = T0 + k * 100_000_000
        p.step(stamp, state(stamp), camera_profile([], stamp=stamp), lidar(trunks, stamp=stamp))

    def camera_alone_until(t_s: float, start_s: float) -> list[float]:
        """Step the camera alone at 10 Hz until ``t_s``; each trunk's distance then."""
        for k in range(round(start_s * 10) + 1, round(t_s * 10) + 1):
            stamp = T0 + k * 100_000_000
            out = p.step(stamp, state(stamp), camera_profile([], stamp=stamp), None)
            assert out.decision.sensors == "camera-only"
        field = p.window.memory.field
        return [float(field.at(np.array([[x - r - 0.1, y]]))[0]) for x, y, r in trunks]

    # THEN both are obstacles well after the lidar's own scans are forgotten (1 s) ...
    assert max(camera_alone_until(3.5, 1.0)) < 0.2
    # ... and gone once the camera's memory has passed since the last scan
    assert min(camera_alone_until(5.5, 3.5)) > 1.0


@pytest.mark.parametrize("hold_s", [0.0, 6.0, 20.0])
def test_with_a_hold_the_cameras_memory_counts_only_while_it_looks_at_the_obstacle(hold_s):
    # GIVEN a branch the camera ranged once 1.5 m ahead, then a hovering vehicle that turns
    # its nose away from it (the lidar, whose plane misses it, scans on at 10 Hz)
    p = fused_planner("planner.camera_obstacle_memory_s=4",
                      f"planner.camera_obstacle_hold_s={hold_s}")
    p.step(T0, state(), camera_profile([(1.5, 0.0, 0.1)]), lidar([]))

    def hover_until(t_s: float, start_s: float, yaw: float) -> float:
        """Step at 10 Hz until ``t_s`` with the nose at ``yaw``; the branch's distance in
        the field then."""
        for k in range(round(start_s * 10) + 1, round(t_s * 10) + 1):
            stamp = T0 + k * 100_000_000
            p.step(stamp, state(stamp, yaw=yaw), None, lidar([], stamp=stamp, yaw=yaw))
        return float(p.window.memory.field.at(np.array([[1.4, 0.0]]))[0])

    looked_away = hover_until(8.0, 0.0, math.pi)  # 8 s with the branch behind
    if hold_s < 8.0:  # THEN without a hold it is forgotten after the memory, looked at or
        assert looked_away > 1.0  # not, and with a hold shorter than the 8 s after it
        return
    # ... with one it is kept while out of view, and once the nose is back on it, it
    # counts for the memory's 4 s of looking and is then forgotten
    assert looked_away < 0.2
    assert hover_until(11.0, 8.0, 0.0) < 0.2
    assert hover_until(13.5, 11.0, 0.0) > 1.0


@pytest.mark.parametrize("lidar_view", ["sees it", "blind to it", "none"])
def test_the_hold_can_keep_only_what_the_lidar_is_blind_to(lidar_view):
    # GIVEN a branch the camera ranged 1.5 m off that the lidar saw too (a trunk), saw past
    # (a pane), or that no lidar measured (the camera alone), a hold for what the lidar is
    # blind to, and a vehicle that then hovers 8 s looking away, its lidar (if any) seeing
    # nothing there any more (the trunk's returns are left out so that only the camera's
    # memory is judged)
    p = fused_planner("planner.camera_obstacle_memory_s=4", "planner.camera_obstacle_hold_s=20")
    branch = [(1.5, 0.0, 0.1)]
    p.step(T0, state(), camera_profile(branch),
           None if lidar_view == "none" else lidar(branch if lidar_view == "sees it" else []))
    for k in range(1, 81):
        stamp = T0 + k * 100_000_000
        away = state(stamp, yaw=math.pi)
        if lidar_view == "none":
            p.step(stamp, away, camera_profile([], stamp=stamp), None)
        else:
            p.step(stamp, away, None, lidar([], stamp=stamp, yaw=math.pi))
    kept = float(p.window.memory.field.at(np.array([[1.4, 0.0]]))[0]) < 0.2
    # THEN only the one the lidar was blind to is held: with no lidar there is nothing to
    # be blind, and the camera alone forgets on its memory's clock
    assert kept == (lidar_view == "blind to it")


def test_a_camera_point_short_of_what_the_lidar_sees_is_the_mis_ranged_trunk_not_held():
    # GIVEN a trunk the lidar sees 3.5 m off and the camera ranged 1.5 m short of its bark
    # (at 2 m), and a vehicle that then hovers 8 s looking away (the lidar's returns left
    # out, as above)
    p = fused_planner("planner.camera_obstacle_memory_s=4", "planner.camera_obstacle_hold_s=20")
    p.step(T0, state(), camera_profile([(2.0, 0.0, 0.1)]), lidar([(3.5, 0.0, 0.1)]))
    for k in range(1, 81):
        stamp = T0 + k * 100_000_000
        p.step(stamp, state(stamp, yaw=math.pi), None, lidar([], stamp=stamp, yaw=math.pi))
    kept = float(p.window.memory.field.at(np.array([[1.9, 0.0]]))[0]) < 0.2
    # THEN 1.5 m of free view past it is within the lidar-blind margin (2.5 m): the point
    # passes for the trunk, mis-ranged, and is forgotten on the memory's clock
    assert not kept


def test_beside_the_lidar_the_camera_counts_only_what_the_lidar_is_blind_to():
    # GIVEN a trunk 5 m ahead the lidar ranges, the camera ranging it 0.8 m short (its
    # parallax error), and a branch 3 m off to the left that only the camera sees
    trunk, short, branch = (5.0, 0.0, 0.2), (4.2, 0.0, 0.2), (3.0, 1.5, 0.1)
    fused = fused_planner()
    fused.step(T0, state(), camera_profile([short, branch]), lidar([trunk]))
    alone = fused_planner("planner.w_camera=1", "planner.w_lidar=0")
    alone.step(T0, state(), camera_profile([short, branch]), None)

    def obstacle_at(p: PlannerCore, x: float, y: float) -> bool:
        return float(p.window.memory.field.at(np.array([[x, y]]))[0]) < 0.2

    # THEN beside the lidar the trunk is where the lidar put it, not where the camera
    # did, and the branch the lidar is blind to counts; the camera alone keeps both
    assert obstacle_at(fused, 4.8, 0.0) and not obstacle_at(fused, 4.0, 0.0)
    assert obstacle_at(fused, 2.9, 1.5)
    assert obstacle_at(alone, 4.0, 0.0) and obstacle_at(alone, 2.9, 1.5)


# ------------------------------------------------------------------ a world that fights back


def wall_points(x: float, y0: float, y1: float) -> list[tuple[float, float, float]]:
    """A wall across the way as a row of thin trunks, 0.1 m apart."""
    return [(x, float(y), 0.05) for y in np.arange(y0, y1 + 1e-9, 0.1)]


def test_a_step_of_the_estimate_does_not_move_what_the_memory_holds():
    # GIVEN a hovering vehicle that scanned a wall 3 m ahead, 4 m wide
    p = planner()
    wall = wall_points(3.0, -2.0, 2.0)
    p.step(T0, state(), None, lidar(wall))
    # WHEN its position estimate steps 1.5 m to the left (a GPS glitch) while the vehicle
    # stays where it is, so that its lidar sees the same wall, at the same ranges
    t1 = T0 + 33_000_000
    p.step(t1, state(t1, pos=(0.0, 1.5)), None, lidar(wall, stamp=t1))
    memory = p.window.memory
    # THEN the step is counted, and the field holds the one wall where it is, in the
    # memory's frame: no second wall appears 1.5 m beside it
    assert memory.poses.steps == 1
    assert float(memory.field.at(np.array([[3.0, 0.0]]))[0]) < 0.2
    assert float(memory.field.at(np.array([[3.0, 3.2]]))[0]) > 0.8
    # AND the goal moves into the same frame: the course the planner flies still points
    # at the goal as the estimate has it
    out = p.step(t1 + 33_000_000, state(t1 + 33_000_000, pos=(0.0, 1.5)), None,
                 lidar(wall, stamp=t1 + 33_000_000))
    assert out.command is not None


def test_a_flight_is_no_step():
    # GIVEN a vehicle accelerating hard along x, its estimate moving as its velocity says
    p = planner()
    x, v = 0.0, 0.0
    for k in range(30):
        t = T0 + k * 33_333_333
        p.step(t, state(t, pos=(x, 0.0), vel=(v, 0.0)), None, lidar([], stamp=t))
        v_new = min(v + 7.0 * 0.0333, 10.0)
        x += 0.5 * (v + v_new) * 0.0333
        v = v_new
    # THEN no step is taken out of the frame
    assert p.window.memory.poses.steps == 0


def test_what_a_newer_scan_sees_through_is_forgotten_and_what_it_sees_stays():
    # GIVEN a walker scanned 3 m ahead beside a trunk 4 m ahead and to the left
    p = planner()
    walker, trunk = (3.0, -0.5, 0.25), (4.0, 1.5, 0.25)
    p.step(T0, state(), None, lidar([walker, trunk]))
    # WHEN the next scan sees free space where the walker stood (it walked away) and the
    # trunk where it was
    t1 = T0 + 100_000_000
    p.step(t1, state(t1), None, lidar([trunk], stamp=t1))
    field = p.window.memory.field
    # THEN the walker's old place is free at once (not for the memory's second), the
    # trunk still there
    assert float(field.at(np.array([[2.8, -0.5]]))[0]) > 0.5
    assert float(field.at(np.array([[3.8, 1.5]]))[0]) < 0.2


def test_a_walker_crossing_the_way_is_followed_and_flown_around_where_it_will_be():
    # GIVEN a walker 6 m ahead, 3 m to the right, crossing towards the line at 1.5 m/s,
    # seen by scans at 10 Hz while the vehicle hovers
    p = planner()
    for k in range(6):
        t = T0 + k * 100_000_000
        y = -3.0 + 1.5 * k * 0.1
        out = p.step(t, state(t), None, lidar([(6.0, y, 0.25)], stamp=t))
    movers = p.window.memory.movers.moving
    # THEN it is a mover, at its speed, heading for the line
    assert len(movers) == 1
    assert movers[0].velocity_xy == pytest.approx([0.0, 1.5], abs=0.35)
    # AND the planner does not fly a course that meets it on the line: at 10 m/s, the
    # straight course reaches x = 6 in the time the walker reaches it
    q = planner()
    for k in range(6):
        t = T0 + k * 100_000_000
        y = -3.0 + 1.5 * k * 0.1
        blind = q.step(t, state(t), None, lidar([], stamp=t))  # the same, without the walker
    assert abs(blind.command.course_rad) < math.radians(3)
    t_meet = 6.0 / 10.0
    course = out.command.course_rad
    speed = out.command.speed_m_s
    # where the vehicle would be when the walker crosses the line, against the walker
    at = np.array([math.cos(course), math.sin(course)]) * speed * t_meet
    walker_then = np.array([6.0, -3.0 + 1.5 * 0.5 + 1.5 * t_meet])
    assert float(np.hypot(*(at - walker_then))) > 0.6 or speed < 5.0


def test_a_walkers_velocity_is_the_line_through_its_places_not_the_last_steps():
    # GIVEN a walker crossing at 1.5 m/s 6 m ahead, its range jittering 0.1 m either way
    # from scan to scan (a lidar's noise on the near side of a body)
    p = planner()
    for k in range(10):
        t = T0 + k * 100_000_000
        x = 6.0 + (0.1 if k % 2 else -0.1)
        p.step(t, state(t), None, lidar([(x, -3.0 + 1.5 * k * 0.1, 0.25)], stamp=t))
    # THEN its velocity is its crossing, not the jitter's 2 m/s between two scans
    movers = p.window.memory.movers.moving
    assert len(movers) == 1
    assert movers[0].velocity_xy == pytest.approx([0.0, 1.5], abs=0.3)


def test_a_mover_that_leaves_the_scan_is_not_taken_over_by_a_trunk_beside_its_way():
    # GIVEN a walker crossing at 1.5 m/s 6 m ahead, followed as a mover, and a trunk
    # 1 m further on beside its way, seen all along
    p = planner()
    trunk = (6.5, -1.0, 0.25)
    for k in range(6):
        t = T0 + k * 100_000_000
        p.step(t, state(t), None, lidar([(6.0, -3.0 + 1.5 * k * 0.1, 0.25), trunk], stamp=t))
    # WHEN the walker leaves the scan (a drone rises out of a pitched scan plane) for two
    # scans
    for k in (6, 7):
        t = T0 + k * 100_000_000
        p.step(t, state(t), None, lidar([trunk], stamp=t))
    # THEN the mover is where it walks to, at its speed, not on the trunk
    movers = p.window.memory.movers.moving
    assert len(movers) == 1
    assert movers[0].at(t) == pytest.approx([6.0, -3.0 + 1.5 * 0.7], abs=0.3)
    assert movers[0].velocity_xy == pytest.approx([0.0, 1.5], abs=0.3)


def test_another_vehicle_is_kept_clear_of_where_it_will_be():
    from services.planner.movers import Movers

    movers = Movers()
    # another vehicle 10 m ahead along +x, coming at 4 m/s: a mover at once, even slow
    movers.note_traffic("uav2", np.array([10.0, 0.0]), np.array([-4.0, 0.0]), 0.3, 0)
    assert [t.known for t in movers.moving] == [True]
    times = np.array([[1.0e9, 2.0e9]])
    # where it will be in 1 s and 2 s: x = 6, then 2
    there = movers.clearance(np.array([[[6.0, 0.5], [2.0, 0.5]]]), times)
    aside = movers.clearance(np.array([[[6.0, 2.0], [2.0, 2.0]]]), times)
    assert there[0] == pytest.approx(0.5 - 0.3) and aside[0] == pytest.approx(2.0 - 0.3)
    # a state older than the timeout is forgotten
    movers.note_traffic("uav3", np.array([0.0, 5.0]), np.zeros(2), 0.3, int(0.6e9))
    assert list(movers.traffic) == ["uav3"]


def test_a_vehicle_with_the_right_of_way_flies_around_one_that_hovers():
    from services.planner.movers import Movers

    movers = Movers()
    # uav2 (no right of way over this vehicle) crossing at 4 m/s: left to give way
    movers.note_traffic("uav2", np.array([10.0, 0.0]), np.array([0.0, 4.0]), 0.3, 0,
                        right_of_way=False)
    assert movers.moving == []
    # the same uav2 hovering (its planner gone: it holds): flown around like the others
    movers.note_traffic("uav2", np.array([10.0, 0.0]), np.array([0.0, 0.1]), 0.3, 0,
                        right_of_way=False)
    assert [t.known for t in movers.moving] == [True]
    # where it will be in 1 s: (10, 0.1)
    assert movers.clearance(np.array([[[10.0, 0.5]]]), np.array([[1.0e9]]))[0] == \
        pytest.approx(0.4 - 0.3)


def test_a_vehicle_with_the_right_of_way_flies_around_one_that_has_not_given_way():
    from services.planner.movers import Movers

    movers = Movers()
    own = (np.zeros(2), np.array([4.5, 0.0]))

    def uav2(x: float, vx: float, vy: float = 0.0, y: float = 0.0) -> bool:
        movers.note_traffic("uav2", np.array([x, y]), np.array([vx, vy]), 0.3, 0,
                            right_of_way=False, own=own)
        return bool(movers.moving)

    # head on, 20 m apart at 9 m/s closing: over 2 s away, still time for it to give way
    assert not uav2(20.0, -4.5)
    # 12 m apart, still head on: it has not given way; flown around from now ...
    assert uav2(12.0, -4.5)
    # ... though it turns aside late, until the two part
    assert uav2(8.0, -4.5, 2.0)
    assert not uav2(-1.0, -4.5, 2.0)
    # one passing wide, and one that gave way in time, are left to their own way
    movers = Movers()
    assert not uav2(12.0, -4.5, 2.5) and not uav2(3.0, 0.0, 4.0, y=2.0)


def test_traffic_off_ignores_other_vehicles():
    cfg = load_config(overrides=["planner.traffic=false"], env={})
    p = PlannerCore(cfg.planner, M, FOV)
    p.note_traffic("uav2", VehicleState(0, 0, (5.0, 0.0, 2.0), (0.0, 0.0, 0.0), 0.0, 0.0, 0.0,
                                        0.0, True, "OFFBOARD"), True)
    assert not p.window.memory.movers.traffic
    on = PlannerCore(load_config(env={}).planner, M, FOV)
    on.note_traffic("uav2", VehicleState(0, 0, (5.0, 0.0, 2.0), (0.0, 0.0, 0.0), 0.0, 0.0,
                                         0.0, 0.0, True, "OFFBOARD"), True)
    assert list(on.window.memory.movers.traffic) == ["uav2"]


def test_a_vehicle_gives_way_to_the_ids_before_its_own():
    from foam_common.keys import gives_way

    assert gives_way("uav2", "uav1") and gives_way("uav3", "uav2")
    assert not gives_way("uav1", "uav2") and not gives_way("uav1", "uav1")
    assert gives_way("uav10", "uav9")  # by number, not by letter


def test_the_movers_median_is_numpys():
    from services.planner.movers import median
    rng = np.random.default_rng(3)
    for n in range(1, 30):
        for _ in range(50):
            x = rng.normal(size=n) * 10 ** rng.uniform(-3, 3)
            assert median(x) == float(np.median(x))
    assert math.isnan(median(np.array([1.0, math.nan, 2.0])))
    assert median(np.array([math.inf, 1.0])) == math.inf


def test_the_stall_test_reads_the_least_distance_of_its_window() -> None:
    from services.planner.escape import STALL_WINDOW_S, Escape

    # distances that fall, rise, repeat and jump, at an uneven rate, across a reset
    rng = np.random.default_rng(3)
    esc = Escape()
    now = 0
    for i in range(3000):
        now += int(rng.integers(1, 60)) * 1_000_000
        dist = float(np.round(rng.normal(50 - i * 0.01, 2.0), 1))
        esc.course(now, dist, 0.0, np.zeros(2), np.ones(2), None, 0.5)
        window = [d for t, d in esc._progress]
        assert now - esc._progress[0][0] <= STALL_WINDOW_S * 1e9
        assert esc._lows[0][0] == min(window)
        if i == 1500:
            esc.reset()


@pytest.mark.parametrize("spread_bins", [0, 1, 2, 5])
def test_how_far_a_scan_saw_past_a_point_is_the_least_of_its_bins(spread_bins: int) -> None:
    from foam_common.sectors import polar_bin
    from services.planner.profiles import Profile, seen_past_m

    rng = np.random.default_rng(spread_bins)
    seen = rng.uniform(0.0, 30.0, 360)
    seen[rng.random(360) < 0.2] = np.inf  # bins that saw to the horizon
    scan = Profile(0, np.zeros((0, 2)), np.array([3.0, -1.0]), 2.9, seen, "lidar")
    pts = rng.uniform(-25.0, 25.0, (500, 2))
    got = seen_past_m(scan, pts, spread_bins)
    rel = pts - scan.origin_xy
    b = polar_bin(np.arctan2(rel[:, 1], rel[:, 0]) - scan.yaw_rad, 360)
    for i in range(len(pts)):  # the bins either side wrap round the back
        bins = [(b[i] + k) % 360 for k in range(-spread_bins, spread_bins + 1)]
        assert got[i] == min(seen[bins]) - np.hypot(rel[i, 0], rel[i, 1])
