"""Planner core: the paper's choice on hand-made vectors, and the foam extensions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from foam_common.config import load_config, planner_preset
from foam_common.messages import Goal, SectorOccupancy, VehicleState
from services.planner.core import (
    PlannerCore,
    carrot_enu,
    fuse,
    min_yaw_cost,
    paper_goal_turn_rad,
    paper_yaw_rad,
    stopping_speed_m_s,
)

FOV = math.radians(90)
M = 9
INF = (math.inf,) * M
T0 = 10_000_000_000


def occ(source: str, p, stamp: int = T0, unknown=None, free=INF) -> SectorOccupancy:
    p = tuple(float(x) for x in p)
    return SectorOccupancy(stamp, 1, source, FOV, p, tuple(unknown or (False,) * M), (5,) * M,
                           INF, tuple(free))


def state(stamp: int = T0, x: float = 0.0, y: float = 0.0, yaw: float = 0.0) -> VehicleState:
    return VehicleState(stamp, 1, (x, y, 2.0), (0.0, 0.0, 0.0), 0.0, 0.0, yaw, 0.0, True,
                        "OFFBOARD")


def planner(*overrides: str) -> PlannerCore:
    """The sector planner unless a mode is given (the speed-keeping planner, the default
    foam mode, is tested in test_fast_planner.py with a polar scan)."""
    cfg = load_config(overrides=["planner.mode=sector", *overrides], env={})
    p = PlannerCore(cfg.planner, M, FOV)
    p.set_goal(Goal(T0, 1, (40.0, 0.0, 2.0), 4.5, 1.0, (0.0, 0.0, 2.0)), state())
    return p


# ------------------------------------------------ the paper


@pytest.mark.parametrize("p, chosen", [
    ([0, 0, 0, 0, 0, 0, 0, 0, 0], 4),  # all free: the median
    ([0, 0, 0, 0, 1, 0, 0, 0, 0], 3),  # blocked ahead: the nearest, left first on a tie
    ([0.1, 0.1, 0.1, 0.2, 0.2, 0, 0.2, 0.1, 0], 5),  # the unique minimum nearest the median
    ([0, .2, .2, .2, .2, .2, .2, .2, 0], 0),  # both ends minimal: left first
    ([.2, .2, .2, .2, .2, .2, .2, .2, 0], 8),
])
def test_min_yaw_cost_on_hand_made_vectors(p, chosen):
    assert min_yaw_cost(np.array(p, float)) == chosen


def test_tolerance_widens_what_counts_as_minimal():
    p = np.array([.05, .2, .2, .2, .06, .2, .2, .2, .2])
    assert min_yaw_cost(p) == 0
    assert min_yaw_cost(p, 0.02) == 4


@pytest.mark.parametrize("chosen, step_deg", [(4, 0), (5, -10), (8, -40), (3, 10), (0, 40)])
def test_paper_yaw_step_is_ten_degrees_per_sector_right_negative(chosen, step_deg):
    got = paper_yaw_rad(0.3, chosen, M, math.radians(10))
    assert math.degrees(got - 0.3) == pytest.approx(step_deg)


def test_paper_fusion_is_eq3_with_weights_summing_to_one():
    c, lidar = occ("camera", [.5, .5, 0, 0, 0, 0, 0, 0, 0]), occ("lidar", [0] * 8 + [1])
    p, _, sensors = fuse(c, lidar, 0.3, 0.7, unknown_as_occupied=False)
    assert sensors == "fused"
    assert np.allclose(p, 0.3 * np.array(c.occupancy) + 0.7 * np.array(lidar.occupancy))


def test_paper_mode_turns_right_when_the_left_is_occupied():
    pl = planner("planner.mode=paper")
    c = occ("camera", [0.3, 0.3, 0.2, 0.1, 0.1, 0, 0, 0, 0])
    lidar = occ("lidar", [0.2, 0.2, 0.2, 0.2, 0.2, 0, 0, 0, 0])
    out = pl.step(T0, state(), c, lidar)
    assert out.decision.chosen_sector == 5 and out.decision.mode == "avoid"
    assert math.degrees(out.command.yaw_rad) == pytest.approx(-10.0)
    assert out.command.speed_m_s == 4.5  # constant speed
    assert out.command.altitude_m == 2.0


def test_paper_mode_turns_to_the_goal_only_as_far_as_the_view_and_free_sectors_reach():
    pl = planner("planner.mode=paper")
    # GIVEN a goal 30 deg left and everything free: it turns to it
    pl.set_goal(Goal(T0, 1, (10.0, 10.0 * math.tan(math.radians(30)), 2.0), 4.5, 1.0, None),
                state())
    out = pl.step(T0, state(), occ("camera", [0] * 9), occ("lidar", [0] * 9))
    assert out.decision.chosen_sector == 4
    assert math.degrees(out.command.yaw_rad) == pytest.approx(30.0)
    # GIVEN the goal behind the vehicle: the turn stops at the outermost sector's centre
    pl.set_goal(Goal(T0, 1, (-10.0, 1.0, 2.0), 4.5, 1.0, None), state())
    out = pl.step(T0, state(), occ("camera", [0] * 9), occ("lidar", [0] * 9))
    assert math.degrees(out.command.yaw_rad) == pytest.approx(40.0)
    # GIVEN a trunk two sectors left of the median: the turn stops one sector left (10 deg)
    pl.set_goal(Goal(T0, 1, (10.0, 10.0, 2.0), 4.5, 1.0, None), state())
    out = pl.step(T0, state(), occ("camera", [0] * 9), occ("lidar", [0, 0, .5, 0, 0, 0, 0, 0, .5]))
    assert out.decision.chosen_sector == 4
    assert math.degrees(out.command.yaw_rad) == pytest.approx(10.0)


@pytest.mark.parametrize("p, goal_deg, turn_deg", [
    ([0] * 9, 3.0, 3.0),  # inside the median sector: straight to it
    ([0] * 9, -30.0, -30.0),
    ([0, 0, 0, .4, 0, 0, 0, 0, 0], 30.0, 5.0),  # the next sector is occupied: half a sector
    ([0, .3, 0, 0, 0, 0, 0, 0, 0], 40.0, 20.0),
    ([0] * 9, 170.0, 40.0),  # never past the outermost sector's centre
])
def test_paper_goal_turn_is_bounded_by_view_and_occupancy(p, goal_deg, turn_deg):
    got = paper_goal_turn_rad(np.array(p, float), math.radians(goal_deg), 0.0, FOV)
    assert math.degrees(got) == pytest.approx(turn_deg)


def test_paper_literal_keeps_the_current_yaw_on_the_median():
    pl = planner(*planner_preset("paper-literal"))
    pl.set_goal(Goal(T0, 1, (10.0, 10.0, 2.0), 4.5, 1.0, None), state())
    out = pl.step(T0, state(yaw=0.2), occ("camera", [0] * 9), occ("lidar", [0] * 9))
    assert out.decision.chosen_sector == 4
    assert out.command.yaw_rad == pytest.approx(0.2)
    assert out.command.course_rad == pytest.approx(0.2)


@pytest.mark.parametrize("chosen", range(M))
def test_the_paper_yaw_step_brings_the_chosen_sector_ahead(chosen):
    from foam_common.sectors import centre_bearings_rad
    turn = paper_yaw_rad(0.0, chosen, M, math.radians(10))
    assert turn == pytest.approx(centre_bearings_rad(M, FOV)[chosen])


# ------------------------------------------------ foam


def test_every_sector_blocked_means_stop():
    pl = planner()
    lidar = occ("lidar", [1 / 9] * 9, free=[0.5] * 9)
    out = pl.step(T0, state(), occ("camera", [1 / 9] * 9), lidar)
    assert out.decision.mode == "stop"
    assert out.command.speed_m_s == 0.0
    assert all(out.decision.blocked)


def test_clearance_blocks_a_short_corridor_even_at_zero_occupancy():
    pl = planner()
    free = [math.inf] * 9
    free[4] = 1.0  # eq. 2 says nothing (a return beside the corridor) but the corridor is short
    out = pl.step(T0, state(), occ("camera", [1 / 9] * 9), occ("lidar", [0] * 9, free=free))
    assert out.decision.blocked[4]
    assert out.decision.chosen_sector in (3, 5)


def test_speed_scales_with_the_free_distance():
    pl = planner()
    free = [3.0] * 9
    out = pl.step(T0, state(), occ("camera", [1 / 9] * 9), occ("lidar", [0] * 9, free=free))
    v = out.command.speed_m_s
    assert 0 < v < 4.5
    assert v <= stopping_speed_m_s(np.array([3.0]), 4.0, 0.25)[0] + 1e-9


def test_stopping_speed_solves_the_braking_equation():
    v = float(stopping_speed_m_s(np.array([10.5]), 4.0, 0.25)[0])
    assert v * 0.25 + v * v / 8.0 == pytest.approx(10.0)
    assert math.isinf(stopping_speed_m_s(np.array([math.inf]), 4.0, 0.25)[0])


def test_goal_directed_choice_heads_for_the_carrot():
    pl = planner()
    # the vehicle is 4 m left of the line: the carrot pulls it right
    out = pl.step(T0, state(y=4.0), occ("camera", [1 / 9] * 9), occ("lidar", [0] * 9))
    assert out.decision.desired_sector > 4
    assert out.command.yaw_rad < 0
    assert carrot_enu(np.array([10.0, 4.0]), np.zeros(2), np.array([40.0, 0]), 6.0)[0] == 16.0


def test_hysteresis_keeps_the_sector_against_a_small_advantage():
    pl = planner()
    free = [math.inf] * 9
    free[4] = 0.5
    lidar = occ("lidar", [0] * 9, free=free)
    first = pl.step(T0, state(), occ("camera", [1 / 9] * 9), lidar).decision.chosen_sector
    other = 3 if first == 5 else 5
    cam = [1 / 9] * 9
    cam[first] += 0.02  # the other side is now slightly better
    cam[other] -= 0.02
    again = pl.step(T0 + 33_000_000, state(T0 + 33_000_000), occ("camera", cam, T0 + 33_000_000),
                    occ("lidar", [0] * 9, T0 + 33_000_000, free=free))
    assert again.decision.chosen_sector == first
    nohyst = planner("planner.hysteresis=false")
    nohyst.step(T0, state(), occ("camera", [1 / 9] * 9), lidar)
    switched = nohyst.step(T0 + 33_000_000, state(T0 + 33_000_000),
                           occ("camera", cam, T0 + 33_000_000),
                           occ("lidar", [0] * 9, T0 + 33_000_000, free=free))
    assert switched.decision.chosen_sector == other


def test_unknown_camera_sector_takes_the_lidar_value_alone():
    cam = occ("camera", [0.5, 0.5, 0, 0, 0, 0, 0, 0, 0],
              unknown=[False, False, False, False, True, False, False, False, False])
    lidar = occ("lidar", [0, 0, 0, 0, 1, 0, 0, 0, 0])
    p, blind, _ = fuse(cam, lidar, 0.5, 0.5, unknown_as_occupied=True)
    assert p[4] == pytest.approx(1.0)  # not 0.5: the camera's "0" there meant "no idea"
    assert not blind.any()
    p, blind, sensors = fuse(cam, None, 0.5, 0.5, unknown_as_occupied=True)
    assert sensors == "camera-only" and blind[4]


def test_arrival_holds_position():
    pl = planner()
    out = pl.step(T0, state(x=39.5), occ("camera", [0] * 9), occ("lidar", [0] * 9))
    assert out.decision.mode == "arrived" and out.command.hold
    # and reports the sensors it is using, not a fixed "fused"
    out = pl.step(T0, state(x=39.5), None, occ("lidar", [0] * 9))
    assert out.decision.mode == "arrived" and out.decision.sensors == "lidar-only"


# ------------------------------------------------ watchdogs


def test_stale_camera_flies_lidar_only_with_a_lower_cap():
    pl = planner()
    old_cam = occ("camera", [0] * 9, stamp=T0 - 1_000_000_000)
    out = pl.step(T0, state(), old_cam, occ("lidar", [0] * 9))
    assert out.decision.sensors == "lidar-only"
    assert out.command.speed_m_s <= 3.0


def test_stale_lidar_flies_camera_only_with_a_lower_cap_still():
    pl = planner()
    out = pl.step(T0, state(), occ("camera", [0] * 9), occ("lidar", [0] * 9, T0 - 10**9))
    assert out.decision.sensors == "camera-only"
    assert out.command.speed_m_s <= 1.5


@pytest.mark.parametrize("mode", ["sector", "foam"])
def test_a_lidar_that_measures_nothing_counts_as_lost(mode):
    # a lidar whose every sector is blind (every beam read 0) is no lidar: the camera flies
    # alone, at its capped speed, instead of fusing "nothing seen" as free
    cfg = load_config(overrides=[f"planner.mode={mode}"], env={})
    pl = PlannerCore(cfg.planner, M, FOV)
    pl.set_goal(Goal(T0, 1, (40.0, 0.0, 2.0), 4.5, 1.0, (0.0, 0.0, 2.0)), state())
    blind = occ("lidar", [0] * 9, unknown=(True,) * M, free=(0.0,) * M)
    out = pl.step(T0, state(), occ("camera", [0] * 9), blind)
    assert out.decision.sensors == "camera-only"
    assert out.command.speed_m_s <= cfg.planner.camera_only_speed_m_s + 1e-9


def test_both_stale_means_one_stop_command_then_silence():
    pl = planner()
    old = T0 - 1_000_000_000
    first = pl.step(T0, state(), occ("camera", [0] * 9, old), occ("lidar", [0] * 9, old))
    assert first.decision.mode == "failsafe"
    assert first.command is not None and first.command.hold and first.command.speed_m_s == 0
    second = pl.step(T0 + 10**8, state(T0 + 10**8), occ("camera", [0] * 9, old),
                     occ("lidar", [0] * 9, old))
    assert second.command is None and second.decision.mode == "failsafe"


def test_a_stale_state_is_a_failsafe():
    pl = planner()
    out = pl.step(T0, state(T0 - 10**9), occ("camera", [0] * 9), occ("lidar", [0] * 9))
    assert out.decision.mode == "failsafe" and out.decision.reason == "vehicle state stale"


def test_without_a_goal_there_is_no_command():
    cfg = load_config(env={})
    out = PlannerCore(cfg.planner, M, FOV).step(T0, state(), None, None)
    assert out.command is None and out.decision.mode == "idle"


def test_a_goal_beside_the_vehicle_means_slow_down_and_turn_to_it():
    pl = planner()
    pl.set_goal(Goal(T0, 1, (0.0, -20.0, 2.0), 4.5, 1.0, (0.0, 0.0, 2.0)), state())
    out = pl.step(T0, state(), occ("camera", [1 / 9] * 9), occ("lidar", [0] * 9))
    assert out.decision.chosen_sector == 8  # the rightmost: the goal is 90 deg right
    assert out.command.speed_m_s <= 1.5
    assert out.command.yaw_rad < 0


def test_a_pocket_is_left_slowly_along_the_longest_corridor():
    pl = planner()
    free = [0.3] * 9
    free[2] = 0.9  # nothing reaches the clearance, one corridor is a little longer
    for k in range(80):  # 2.6 s of everything blocked
        t = T0 + k * 33_333_333
        out = pl.step(t, state(t), occ("camera", [1 / 9] * 9, t),
                      occ("lidar", [1 / 9] * 9, t, free=free))
    assert out.decision.reason == "creeping out"
    assert out.decision.chosen_sector == 2 and out.command.speed_m_s == 0.5


def test_turning_in_place_keeps_one_side_until_something_opens():
    # GIVEN everything blocked, the left a little freer at first, then the right
    pl = planner()
    turns = []
    for k in range(20):
        t = T0 + k * 33_333_333
        free = [0.5] * 9
        free[0 if k < 5 else 8] = 1.0  # what looks freer changes with the view
        out = pl.step(t, state(t), occ("camera", [1 / 9] * 9, t),
                      occ("lidar", [1 / 9] * 9, t, free=free))
        assert out.decision.reason == "no free sector"
        turns.append(out.command.yaw_rad)
    # THEN it keeps turning left (positive), not rocking between the two views
    assert all(y > 0 for y in turns)


@pytest.mark.parametrize("preset", [(), ("planner.mode=paper",)])
def test_below_half_the_altitude_it_climbs_on_the_spot(preset):
    pl = planner(*preset)
    low = VehicleState(T0, 1, (0.0, 0.0, 0.4), (0.0, 0.0, 0.0), 0.0, 0.0, 0.0, 0.0, True,
                       "OFFBOARD")
    out = pl.step(T0, low, occ("camera", [1 / 9] * 9), occ("lidar", [1 / 9] * 9))
    assert out.decision.mode == "climb"
    assert out.command.speed_m_s == 0.0 and out.command.altitude_m == 2.0
    out = pl.step(T0, state(), occ("camera", [1 / 9] * 9), occ("lidar", [1 / 9] * 9))
    assert out.decision.mode != "climb" and out.command.speed_m_s > 0


def test_turn_sweep_counts_the_corridors_the_velocity_crosses():
    # GIVEN 4.3 m/s straight ahead, a tree 2.2 m ahead, far left open, right half open
    free = [12.0, 2.4, 2.2, 2.2, 2.3, 7.5, 7.5, 7.4, 7.4]
    moving = VehicleState(T0, 1, (0.0, 0.0, 2.0), (4.3, 0.0, 0.0), 0.0, 0.0, 0.0, 0.0, True,
                          "OFFBOARD")
    plain, sweep = planner(), planner("planner.turn_sweep=true")
    lidar = occ("lidar", [1 / 9] * 9, free=free)
    cam = occ("camera", [1 / 9] * 9)
    a = plain.step(T0, moving, cam, lidar)
    b = sweep.step(T0, moving, cam, lidar)
    # THEN without it the far-left opening costs nothing for the tree in between; with it,
    # a left turn is only as fast as the 2.2 m corridors it crosses allow
    assert sweep._sweep_speed(moving, np.array(free))[0] == pytest.approx(
        float(stopping_speed_m_s(np.array([2.2]), 4.0, 0.5, 0.55)[0]))
    assert b.command.speed_m_s <= a.command.speed_m_s
    assert b.decision.chosen_sector != 0 or b.command.speed_m_s < 2.0
