"""The bridge's link logic, driven without a link: heartbeats and telemetry in, actions out."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from foam_common.config import load_config
from foam_common.messages import LidarScan, PlannerDecision, VelocityCommand
from services.mavlink_bridge import core
from services.mavlink_bridge import link as ln

PX4, ARDUPILOT, GCS = 12, 3, 8
OFFBOARD = core.px4_custom_mode(6)
POSCTL = core.px4_custom_mode(3)
ARMED = core.MAV_MODE_FLAG_SAFETY_ARMED | core.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def link(*overrides: str) -> ln.LinkCore:
    return ln.LinkCore(load_config(overrides=list(overrides), env={}).bridge)


def cmd(speed: float = 4.0) -> VelocityCommand:
    return VelocityCommand(1, 1, 1, speed, 0.0, 0.0, 2.0, False)


def decision(mode: str = "cruise") -> PlannerDecision:
    return PlannerDecision(1, 1, 1, (0.0,) * 9, (False,) * 9, 4, 4, mode, "fused", 4.0, 10.0,
                           "", True)


def of(actions: list, kind: type) -> list:
    return [a for a in actions if isinstance(a, kind)]


def commands(actions: list) -> list[int]:
    return [a.command for a in of(actions, ln.SendCommand)]


def with_state(c: ln.LinkCore, t: float, autopilot: int = PX4, custom: int = POSCTL,
               base: int = ARMED) -> list:
    """A heartbeat, an attitude and a position at ``t``."""
    out = c.on_heartbeat(t, autopilot, 1, 1, base, custom)
    c.on_attitude(0.0, 0.0, 0.0, 0.0)
    return out + c.on_local_position(int(t * 1e9), (0.0, 0.0, -2.0), (0.0, 0.0, 0.0))


def test_the_ids_are_common_xml_s():
    assert (ln.MAV_CMD_NAV_LAND, ln.MAV_CMD_NAV_TAKEOFF, ln.MAV_CMD_DO_SET_MODE,
            ln.MAV_CMD_COMPONENT_ARM_DISARM, ln.MAV_CMD_SET_MESSAGE_INTERVAL) == (
        mavlink2.MAV_CMD_NAV_LAND, mavlink2.MAV_CMD_NAV_TAKEOFF, mavlink2.MAV_CMD_DO_SET_MODE,
        mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL)
    assert (ln.MSG_SYS_STATUS, ln.MSG_ATTITUDE, ln.MSG_LOCAL_POSITION_NED,
            ln.MSG_GLOBAL_POSITION_INT) == (
        mavlink2.MAVLINK_MSG_ID_SYS_STATUS, mavlink2.MAVLINK_MSG_ID_ATTITUDE,
        mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)


def test_without_an_autopilot_only_our_heartbeat_goes_out_once_a_second():
    c = link()
    sent = [c.tick(t, cmd(), 0.0, True, None, None) for t in np.arange(1.0, 3.05, 0.05)]
    assert sum(len(of(a, ln.SendHeartbeat)) for a in sent) == 3
    assert all(len(a) == len(of(a, ln.SendHeartbeat)) for a in sent)
    # a ground station's heartbeat is not an autopilot
    assert c.on_heartbeat(3.0, GCS, 255, 190, 0, 0) == [] and c.target is None


def test_px4_streams_first_then_offboard_then_arms():
    c = link("bridge.arm=true")
    found = with_state(c, 1.0, base=core.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
    assert c.target == (1, 1) and c.autopilot == "px4" and of(found, ln.PublishState)
    first = c.tick(1.0, cmd(), 0.0, True, None, None)
    assert commands(first).count(ln.MAV_CMD_SET_MESSAGE_INTERVAL) == 4
    sp = of(first, ln.SendSetpoint)[0].setpoint
    assert sp.vy_ned == pytest.approx(4.0) and sp.type_mask == core.MASK_VELOCITY_YAW
    assert of(first, ln.LinkChanged)[0].link == "streaming"
    assert ln.MAV_CMD_DO_SET_MODE not in commands(first)  # PX4 refuses OFFBOARD this early
    asked = []
    for t in np.arange(1.05, 2.5, 0.05):
        with_state(c, t, base=core.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        asked += [(t, a) for a in of(c.tick(t, cmd(), 0.0, False, None, None), ln.SendCommand)]
    (t_mode, mode), = asked
    assert t_mode > 1.0 + ln.OFFBOARD_AFTER_S and mode.params[:2] == (1, 6)  # main mode 6
    c.on_heartbeat(2.6, PX4, 1, 1, core.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, OFFBOARD)
    assert ln.MAV_CMD_COMPONENT_ARM_DISARM not in commands(c.tick(2.6, cmd(), 0.0, True, None,
                                                                  None))  # 0.5 s after asking
    assert ln.MAV_CMD_COMPONENT_ARM_DISARM in commands(c.tick(3.0, cmd(), 0.0, True, None,
                                                              None))


def test_ardupilot_asks_for_guided_at_once_and_takes_off_once_armed():
    c = link("bridge.arm=true", "bridge.takeoff_m=3")
    with_state(c, 100.0, ARDUPILOT, custom=5, base=core.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
    first = of(c.tick(100.0, cmd(), 0.0, True, None, None), ln.SendCommand)
    assert first[-1].command == ln.MAV_CMD_DO_SET_MODE and first[-1].params[1] == 4  # GUIDED
    with_state(c, 100.1, ARDUPILOT, custom=4, base=ARMED)
    takeoff = of(c.tick(100.1, cmd(), 0.0, True, None, None), ln.SendCommand)
    assert [a.command for a in takeoff] == [ln.MAV_CMD_NAV_TAKEOFF] and takeoff[0].params[6] == 3
    assert ln.MAV_CMD_NAV_TAKEOFF not in commands(c.tick(100.2, cmd(), 0.0, True, None, None))


def test_a_lost_planner_stops_the_stream_and_asks_for_a_hold_once():
    c = link()
    with_state(c, 1.0, ARDUPILOT, custom=4)
    c.tick(1.0, cmd(), 0.0, True, None, None)
    lost = c.tick(1.1, cmd(), 2.0, True, None, None)  # command_lost_s = 1.5
    assert not of(lost, ln.SendSetpoint) and of(lost, ln.LinkChanged)[0].link == "lost"
    assert of(lost, ln.SendCommand)[0].params[1] == core.ARDUCOPTER["BRAKE"]
    again = c.tick(1.2, cmd(), 2.1, True, None, None)
    assert not of(again, ln.SendCommand) and not of(again, ln.SendSetpoint)
    stale = c.tick(1.3, cmd(), 0.5, True, None, None)  # stale: a zero-velocity hold is sent
    sp = of(stale, ln.SendSetpoint)[0].setpoint
    assert (sp.vx_ned, sp.vy_ned) == (0.0, 0.0) and of(stale, ln.LinkChanged)[0].link == "hold"
    assert of(stale, ln.SendSetpoint)[0].command_stamp_ns is None  # our hold, not the command


def test_a_streamed_setpoint_names_its_command_so_its_wire_age_is_counted():
    c = link()
    with_state(c, 1.0, ARDUPILOT, custom=4)
    sent = of(c.tick(1.0, cmd(), 0.0, True, None, None), ln.SendSetpoint)
    assert sent[0].command_stamp_ns == cmd().stamp_ns
    ms = 1_000_000
    assert [core.wire_age_bucket(a * ms) for a in (12, 50, 51, 100, 299, 301)] == [
        "wire_age_le_50ms", "wire_age_le_50ms", "wire_age_le_100ms", "wire_age_le_100ms",
        "wire_age_le_300ms", "wire_age_over_300ms"]


def test_a_non_finite_command_is_counted_and_never_streamed():
    c = link()
    with_state(c, 1.0, ARDUPILOT, custom=4)
    out = c.tick(1.0, VelocityCommand(1, 1, 1, math.nan, 0.0, 0.0, 2.0, False), 0.0, True,
                 None, None)
    assert ln.Count("rejected") in out
    sp = of(out, ln.SendSetpoint)[0].setpoint
    assert all(math.isfinite(v) for v in (sp.vx_ned, sp.vy_ned, sp.vz_ned, sp.yaw_ned))
    assert (sp.vx_ned, sp.vy_ned) == (0.0, 0.0)


def test_a_silent_autopilot_is_forgotten_after_five_seconds():
    c = link()
    with_state(c, 1.0, ARDUPILOT, custom=4)
    c.tick(1.0, cmd(), 0.0, True, None, None)
    assert c.tick(5.9, cmd(), 0.0, True, None, None)
    gone = c.tick(6.1, cmd(), 0.0, True, None, None)
    assert of(gone, ln.LinkChanged)[0].link == "waiting" and c.target is None
    assert not of(gone, ln.SendSetpoint)


def test_arrival_lands_once_when_asked_and_refusals_are_logged():
    c = link("bridge.land_on_arrival=true")
    with_state(c, 1.0, ARDUPILOT, custom=4)
    land = commands(c.tick(1.0, cmd(), 0.0, True, decision("arrived"), None))
    assert land.count(ln.MAV_CMD_NAV_LAND) == 1
    assert ln.MAV_CMD_NAV_LAND not in commands(c.tick(1.1, cmd(), 0.0, True,
                                                      decision("arrived"), None))
    refused = c.on_command_ack(ln.MAV_CMD_NAV_LAND, 4)
    assert of(refused, ln.Log)[0].level >= 40 and c.acks[ln.MAV_CMD_NAV_LAND] == 4


def test_the_scan_goes_out_as_obstacle_distance_at_10_hz():
    c = link()
    with_state(c, 1.0, ARDUPILOT, custom=4)
    scan = LidarScan(1, 1, -math.pi, 2 * math.pi / 360, 40.0, np.full(360, 5.0, np.float32))
    sent = [of(c.tick(t, cmd(), 0.0, False, None, scan), ln.SendObstacleDistance)
            for t in np.arange(1.0, 2.0, 0.02)]
    assert sum(map(len, sent)) == 10
    first = next(s for s in sent if s)[0]
    assert len(first.distances_cm) == core.OBSTACLE_BINS and set(first.distances_cm) == {500}
    off = link("bridge.obstacle_distance=false")
    with_state(off, 1.0, ARDUPILOT, custom=4)
    assert not of(off.tick(1.0, cmd(), 0.0, True, None, scan), ln.SendObstacleDistance)


def test_the_link_state_is_reported_on_changes_only():
    c = link()
    assert c.set_link("waiting", "open") and c.set_link("waiting", "again") == []
    assert c.set_link("streaming", "ok")[0].link == "streaming"


def test_a_slow_link_clamps_the_speed_by_its_round_trip():
    c = link()  # latency_budget_m = 0.5
    with_state(c, 100.0, ARDUPILOT, custom=4)
    sync = of(c.tick(100.0, cmd(), 0.0, True, None, None), ln.SendTimesync)
    assert len(sync) == 1 and c.round_trip_s is None
    c.on_timesync(100.002, tc1=123, ts1=sync[0].ts1)  # 2 ms: a wire, no clamp
    fast = of(c.tick(100.01, cmd(4.5), 0.0, True, None, None), ln.SendSetpoint)[0].setpoint
    assert math.hypot(fast.vx_ned, fast.vy_ned) == pytest.approx(4.5)
    c.on_timesync(101.4, tc1=123, ts1=int(101.0 * 1e9))  # 400 ms: a radio link's 200 ms each way
    slow = of(c.tick(101.41, cmd(4.5), 0.0, True, None, None), ln.SendSetpoint)[0].setpoint
    assert math.hypot(slow.vx_ned, slow.vy_ned) == pytest.approx(0.5 / 0.4)
    c.on_timesync(101.5, tc1=0, ts1=5)  # a request from someone else: not a round trip
    assert c.round_trip_s == pytest.approx(0.4)
    off = core.latency_speed_cap(load_config(overrides=["bridge.latency_budget_m=0"],
                                             env={}).bridge, 0.4)
    assert off == 12.0  # the plain max_speed_m_s
