"""The sim autopilot's PX4 and ArduPilot semantics (time passed in)."""

from __future__ import annotations

from foam_common.mavlink_wire import mavutil
from services.mavlink_bridge import core
from sim.autopilot import MAV_RESULT_ACCEPTED, MAV_RESULT_DENIED, AutopilotModel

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
    assert ap.target.vy_enu_m_s == 2.0  # NED x (north) is ENU y
    ap.tick(3.9)
    assert ap.target.vy_enu_m_s == 2.0
    ap.tick(4.1)
    assert ap.mode == "GUIDED" and ap.target.vy_enu_m_s == 0.0


def test_arming_and_body_frames():
    ap = AutopilotModel("px4", armed=False)
    assert ap.base_mode() & core.MAV_MODE_FLAG_SAFETY_ARMED == 0
    assert ap.on_command(0.0, M.MAV_CMD_COMPONENT_ARM_DISARM, [1, 0, 0, 0, 0, 0, 0]) == 0
    assert ap.base_mode() & core.MAV_MODE_FLAG_SAFETY_ARMED
    ap.on_setpoint(0.0, M.MAV_FRAME_BODY_OFFSET_NED, core.MASK_VELOCITY_YAW, 1, 0, 0, 0)
    assert ap.setpoints_seen == 0 and "ignored" in ap.events[-1]
    assert ap.on_command(0.0, 31337, [0] * 7) == 3  # UNSUPPORTED, still answered


class _Quad:
    """What the model reads of the vehicle: position, velocity, the yaw setpoint."""

    def __init__(self, z: float, vz: float = 0.0) -> None:
        import numpy as np

        from foam_common.setpoints import VelocityTargetEnu

        self.pos = np.array([0.0, 0.0, z])
        self.vel = np.array([0.0, 0.0, vz])
        self.setpoint = VelocityTargetEnu(0.0, 0.0, 0.0, z)
        self.motors_on = True


def test_on_the_ground_disarmed_the_motors_are_off_and_takeoff_is_refused():
    ap = AutopilotModel("ardupilot", "GUIDED", armed=False)
    quad = _Quad(0.31)
    ap.setpoint_for(quad, 2.0)
    assert quad.motors_on is False
    assert ap.on_command(0.0, mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, [0] * 6 + [2.0]) == \
        MAV_RESULT_DENIED


def test_ardupilot_takes_off_before_velocity_setpoints_count_then_lands_and_disarms():
    ap = AutopilotModel("ardupilot", "GUIDED", armed=False)
    ap.on_command(0.0, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1] + [0] * 6)
    assert ap.on_command(0.0, mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, [0] * 6 + [2.0]) == \
        MAV_RESULT_ACCEPTED
    ap.on_setpoint(0.1, mavutil.mavlink.MAV_FRAME_LOCAL_NED, core.MASK_VELOCITY_YAW, 3.0, 0.0,
                   0.0, 0.0)
    low = ap.setpoint_for(_Quad(0.5), 2.0)
    assert (low.vx_enu_m_s, low.altitude_m) == (0.0, 2.0)  # climbing, not yet travelling
    high = ap.setpoint_for(_Quad(1.9), 2.0)
    assert high.vy_enu_m_s == 3.0  # north in NED is y in ENU: the setpoint counts now
    ap.on_command(1.0, mavutil.mavlink.MAV_CMD_NAV_LAND, [0] * 7)
    landed = _Quad(0.31)
    ap.setpoint_for(landed, 2.0)
    assert ap.armed is False and landed.motors_on is False and "landed: disarmed" in ap.events


def test_an_autopilot_refusing_the_flight_mode_denies_it_and_holds():
    for kind, mode, held in (("px4", OFFBOARD, "POSCTL"), ("ardupilot", GUIDED, "LOITER")):
        ap = AutopilotModel(kind)
        ap.refuse_flight_mode = True
        stream(ap, 0.0, 1.5)
        assert ap.on_command(1.5, M.MAV_CMD_DO_SET_MODE, mode) == MAV_RESULT_DENIED
        assert ap.mode == held and any("refused" in e for e in ap.events)
        ap.refuse_flight_mode = False  # the pilot flips the switch back
        assert ap.on_command(1.6, M.MAV_CMD_DO_SET_MODE, mode) == MAV_RESULT_ACCEPTED
