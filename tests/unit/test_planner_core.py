"""Planner core: the paper's choice on hand-made vectors, eq. 3, the watchdogs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from foam_common.config import load_config, planner_preset
from foam_common.messages import Goal, SectorOccupancy, VehicleState
from services.planner.core import PlannerCore, carrot_enu
from services.planner.fusion import fuse
from services.planner.paper import min_yaw_cost, paper_goal_turn_rad, paper_yaw_rad

FOV = math.radians(90)
M = 9
INF = (math.inf,) * M
T0 = 10_000_000_000


def occ(source: str, p, stamp: int = T0, unknown=None, free=INF) -> SectorOccupancy:
    """A sensor's occupancy with an open polar profile (nothing within range all round;
    the camera's view free inside its field of view)."""
    p = tuple(float(x) for x in p)
    bins = -np.pi + (np.arange(360) + 0.5) * (2 * np.pi / 360)
    seen = np.full(360, np.inf, np.float32) if source == "lidar" else \
        np.where(np.abs(bins) <= FOV / 2, 30.0, 0.0).astype(np.float32)
    return SectorOccupancy(stamp, 1, source, FOV, p, tuple(unknown or (False,) * M), (5,) * M,
                           INF, tuple(free), polar_range_m=np.full(360, np.inf, np.float32),
                           polar_seen_m=seen)


def state(stamp: int = T0, x: float = 0.0, y: float = 0.0, yaw: float = 0.0) -> VehicleState:
    return VehicleState(stamp, 1, (x, y, 2.0), (0.0, 0.0, 0.0), 0.0, 0.0, yaw, 0.0, True,
                        "OFFBOARD")


def planner(*overrides: str) -> PlannerCore:
    """The foam planner unless a mode is given (its dynamic window is tested in
    test_foam_planner.py on hand-made scans)."""
    cfg = load_config(overrides=list(overrides), env={})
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


def test_without_goal_direction_the_carrot_on_the_line_pulls_back_to_it():
    pl = planner("planner.goal_directed=false")
    # the vehicle is 4 m left of the line: the carrot pulls it right
    out = pl.step(T0, state(y=4.0), occ("camera", [1 / 9] * 9), occ("lidar", [0] * 9))
    assert out.decision.desired_sector > 4
    assert out.command.course_rad < 0
    assert carrot_enu(np.array([10.0, 4.0]), np.zeros(2), np.array([40.0, 0]), 6.0)[0] == 16.0


def test_foam_without_a_range_profile_holds():
    # GIVEN the camera's eq. 1 alone (no metric depth: no polar profile) and no lidar
    pl = planner()
    cam = SectorOccupancy(T0, 1, "camera", FOV, (0.0,) * M, (False,) * M, (5,) * M, INF, INF)
    out = pl.step(T0, state(), cam, None)
    # THEN nothing is known to be free: it holds where it is
    assert out.command.speed_m_s == 0.0 and out.decision.mode == "stop"


def test_unknown_camera_sector_takes_the_lidar_value_alone():
    cam = occ("camera", [0.5, 0.5, 0, 0, 0, 0, 0, 0, 0],
              unknown=[False, False, False, False, True, False, False, False, False])
    lidar = occ("lidar", [0, 0, 0, 0, 1, 0, 0, 0, 0])
    p, blind, _ = fuse(cam, lidar, 0.5, 0.5, unknown_as_occupied=True)
    assert p[4] == pytest.approx(1.0)  # not 0.5: the camera's "0" there meant "no idea"
    assert not blind.any()
    p, blind, sensors = fuse(cam, None, 0.5, 0.5, unknown_as_occupied=True)
    assert sensors == "camera-only" and blind[4]


def test_arrival_settles_on_the_goal_itself():
    pl = planner()
    # half a metre short of the goal at (40, 0), inside its 1 m circle
    out = pl.step(T0, state(x=39.5), occ("camera", [0] * 9), occ("lidar", [0] * 9))
    assert out.decision.mode == "arrived" and not out.command.hold
    # on to its centre, slowly: where it stops is then as good as the estimate
    assert out.command.speed_m_s == pytest.approx(0.5)
    assert out.command.course_rad == pytest.approx(0.0, abs=1e-9)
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


@pytest.mark.parametrize("mode", ["paper", "foam"])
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
