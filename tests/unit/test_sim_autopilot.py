"""The sim autopilot's PX4 and ArduPilot semantics (time passed in)."""

from __future__ import annotations

from services.mavlink_bridge import core
from services.mavlink_bridge.wire import mavutil
from sim.autopilot import AutopilotModel

M = mavutil.mavlink
OFFBOARD = [1, 6, 0, 0, 0, 0, 0]
GUIDED = [1, 4, 0, 0, 0, 0, 0]


def stream(ap: AutopilotModel, t0: float, t1: float, vx: float = 2.0) -> None:
    t = t0
    while t <= t1:
        ap.on_setpoint(t, M.MAV_FRAME_LOCAL_NED, core.MASK_VELOCITY_YAW, vx, 0.0, 0.0, 0.0)
        ap.tick(t)
        t += 0.05


def test_px4_refuses_offboard_without_a_setpoint_stream():
    ap = AutopilotModel("px4")
    assert ap.on_command(0.0, M.MAV_CMD_DO_SET_MODE, OFFBOARD) == 2  # DENIED
    assert ap.mode == "POSCTL"
    stream(ap, 0.0, 1.2)
    assert ap.on_command(1.2, M.MAV_CMD_DO_SET_MODE, OFFBOARD) == 0
    assert ap.mode == "OFFBOARD"
    assert ap.custom_mode() == core.px4_custom_mode(6)


def test_px4_falls_back_to_position_mode_one_second_after_the_stream_stops():
    ap = AutopilotModel("px4")
    stream(ap, 0.0, 1.5)
    ap.on_command(1.5, M.MAV_CMD_DO_SET_MODE, OFFBOARD)
    ap.tick(2.4)
    assert ap.mode == "OFFBOARD"  # 0.9 s without a setpoint: still offboard
    ap.tick(2.6)
    assert ap.mode == "POSCTL"  # past COM_OF_LOSS_T


def test_ardupilot_guided_stops_after_three_seconds_and_stays_guided():
    ap = AutopilotModel("ardupilot")
    assert ap.on_command(0.0, M.MAV_CMD_DO_SET_MODE, GUIDED) == 0
    stream(ap, 0.0, 1.0)
    assert ap.target.vy_enu == 2.0  # NED x (north) is ENU y
    ap.tick(3.9)
    assert ap.target.vy_enu == 2.0
    ap.tick(4.1)
    assert ap.mode == "GUIDED" and ap.target.vy_enu == 0.0


def test_arming_and_body_frames():
    ap = AutopilotModel("px4", armed=False)
    assert ap.base_mode() & core.MAV_MODE_FLAG_SAFETY_ARMED == 0
    assert ap.on_command(0.0, M.MAV_CMD_COMPONENT_ARM_DISARM, [1, 0, 0, 0, 0, 0, 0]) == 0
    assert ap.base_mode() & core.MAV_MODE_FLAG_SAFETY_ARMED
    ap.on_setpoint(0.0, M.MAV_FRAME_BODY_OFFSET_NED, core.MASK_VELOCITY_YAW, 1, 0, 0, 0)
    assert ap.setpoints_seen == 0 and "ignored" in ap.events[-1]
    assert ap.on_command(0.0, 31337, [0] * 7) == 3  # UNSUPPORTED, still answered
