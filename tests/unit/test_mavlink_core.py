"""The bridge's mapping, contract-tested against pymavlink's own encoder and decoder."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from foam_common import frames
from foam_common.config import load_config
from foam_common.messages import LidarScan, VehicleState, VelocityCommand
from services.mavlink_bridge import core

CFG = load_config(env={}).bridge


class Sink:
    def __init__(self) -> None:
        self.data = b""

    def write(self, b: bytes) -> None:
        self.data += b


def roundtrip(build):
    sink = Sink()
    tx = mavlink2.MAVLink(sink, srcSystem=1, srcComponent=191)
    build(tx)
    rx = mavlink2.MAVLink(None)
    msgs = rx.parse_buffer(sink.data)
    assert msgs and len(msgs) == 1
    return msgs[0]


@pytest.mark.parametrize("kw, mask", [
    ({"yaw": True}, 2503), ({"yaw_rate": True}, 1479), ({}, 3527)])
def test_type_mask_table(kw, mask):
    assert core.type_mask(**kw) == mask
    assert mask & mavlink2.POSITION_TARGET_TYPEMASK_X_IGNORE


def test_px4_and_ardupilot_modes():
    assert core.px4_custom_mode(6) == 6 << 16
    assert core.px4_mode_name(core.px4_custom_mode(4, 3)) == "AUTO.LOITER"
    assert core.set_mode_params("px4", "OFFBOARD") == (1, 6, 0)
    assert core.set_mode_params("px4", "AUTO.LOITER") == (1, 4, 3)
    assert core.set_mode_params("ardupilot", "GUIDED") == (1, 4, 0)
    assert core.mode_name("ardupilot", 17) == "BRAKE"
    assert core.autopilot_kind(12) == "px4" and core.autopilot_kind(3) == "ardupilot"
    with pytest.raises(ValueError, match="not one of"):
        core.set_mode_params("px4", "WARP")


def state(x=0.0, y=0.0, z=2.0, yaw=0.0) -> VehicleState:
    return VehicleState(1, 1, (x, y, z), (0.0, 0.0, 0.0), 0.0, 0.0, yaw, 0.0, True, "OFFBOARD")


def cmd(speed=4.0, course=0.0, yaw=0.0, alt=2.0, hold=False) -> VelocityCommand:
    return VelocityCommand(1, 1, 1, speed, course, yaw, alt, hold)


def test_a_fresh_command_becomes_a_velocity_and_yaw_setpoint():
    d = core.decide(CFG, cmd(4.0, math.radians(90), math.radians(90)), 0.05, state(), (0, 0))
    assert d.link == "streaming" and not d.clamped
    sp = d.setpoint
    assert sp.vx_ned == pytest.approx(4.0) and sp.vy_ned == pytest.approx(0.0, abs=1e-9)
    assert sp.yaw_ned == pytest.approx(0.0, abs=1e-9) and sp.type_mask == 2503


def test_the_setpoint_survives_pymavlink_encoding():
    sp = core.decide(CFG, cmd(3.0, 0.3, 0.3), 0.0, state(), (0, 0)).setpoint
    msg = roundtrip(lambda tx: tx.set_position_target_local_ned_send(
        123, 1, 1, mavlink2.MAV_FRAME_LOCAL_NED, sp.type_mask, 0, 0, 0, sp.vx_ned, sp.vy_ned,
        sp.vz_ned, 0, 0, 0, sp.yaw_ned, 0))
    assert msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert msg.type_mask == 2503 and msg.coordinate_frame == 1
    assert (msg.vx, msg.vy) == pytest.approx((sp.vx_ned, sp.vy_ned), abs=1e-6)
    assert math.hypot(msg.vx, msg.vy) == pytest.approx(3.0, abs=1e-5)
    assert msg.yaw == pytest.approx(frames.yaw_enu_to_ned(0.3), abs=1e-6)


def test_stale_then_lost_then_fresh():
    c = cmd()
    assert core.decide(CFG, c, 0.1, state(), None).link == "streaming"
    stale = core.decide(CFG, c, 0.5, state(), None)
    assert stale.link == "hold" and (stale.setpoint.vx_ned, stale.setpoint.vy_ned) == (0, 0)
    lost = core.decide(CFG, c, 2.0, state(), None)
    assert lost.link == "lost" and lost.setpoint is None  # nothing on the wire
    assert core.decide(CFG, None, 0.0, state(), None).setpoint is None


def test_non_finite_and_out_of_envelope_commands_never_reach_the_wire():
    nan = VelocityCommand(1, 1, 1, float("nan"), 0.0, 0.0, 2.0, False)
    d = core.decide(CFG, nan, 0.0, state(), None)
    assert d.rejected and d.setpoint.vx_ned == 0.0 and d.setpoint.vy_ned == 0.0
    fast = core.decide(CFG, cmd(speed=40.0), 0.0, state(), None)
    assert fast.clamped and math.hypot(fast.setpoint.vx_ned, fast.setpoint.vy_ned) == \
        pytest.approx(CFG.max_speed_m_s)
    high = core.decide(CFG, cmd(alt=500.0), 0.0, state(z=29.9), None)
    assert high.clamped and high.setpoint.vz_ned >= -CFG.z_gain * 0.1 - 1e-9  # no climb past


def test_the_geofence_stops_outward_motion():
    edge = state(x=CFG.geofence_radius_m - 0.5)
    out = core.decide(CFG, cmd(4.0, 0.0), 0.0, edge, (0.0, 0.0))
    assert out.clamped and abs(out.setpoint.vy_ned) < 1e-9  # no east (outward) velocity left
    back = core.decide(CFG, cmd(4.0, math.pi), 0.0, edge, (0.0, 0.0))
    assert not back.clamped and back.setpoint.vy_ned == pytest.approx(-4.0)


def test_obstacle_distance_bins_follow_mavlink():
    n = 360
    r = np.full(n, np.inf, np.float32)
    # ccw beam k at angle -pi + k deg; a wall 3 m at 12 deg to the RIGHT (clockwise 12 deg)
    k_right = 180 - 12
    r[k_right] = 3.0
    r[0:5] = 0.0  # nothing back from behind
    scan = LidarScan(1, 1, -math.pi, math.radians(1), 40.0, r)
    dist, lo, hi = core.obstacle_distances(scan)
    assert len(dist) == 72 and hi == 4000
    assert dist[2] == 300  # bin 2 covers 10-15 deg clockwise
    assert dist[0] == hi + 1  # straight ahead: nothing seen
    msg = roundtrip(lambda tx: tx.obstacle_distance_send(1, 0, dist, 5, lo, hi, 5.0, 0.0,
                                                         mavlink2.MAV_FRAME_BODY_FRD))
    assert list(msg.distances) == dist and msg.frame == 12


def test_state_from_ned_telemetry():
    s = core.vehicle_state(5, 1, (10.0, 20.0, -2.0), (1.0, 0.0, -0.5), 0.1, 0.2, 0.0, 0.3,
                           True, "OFFBOARD")
    assert s.position_enu_m == (20.0, 10.0, 2.0) and s.velocity_enu_m_s == (0.0, 1.0, 0.5)
    assert s.yaw_rad == pytest.approx(math.pi / 2)  # facing north
    assert s.pitch_rad == pytest.approx(-0.2)  # nose up in NED is negative pitch in FLU
    assert s.yaw_rate_rad_s == pytest.approx(-0.3)


def test_the_apm_capture_yields_no_exception_and_no_telemetry(shared_data):
    from foam_common.mavlink_wire import mavutil

    data = (shared_data / "apm_capture.mavlink").read_bytes()
    rx = mavutil.mavlink.MAVLink(None)
    rx.robust_parsing = True
    good = []
    for i in range(len(data)):  # byte by byte, as a serial port delivers it
        m = rx.parse_char(data[i:i + 1])
        if m is not None and m.get_type() in ("LOCAL_POSITION_NED", "ATTITUDE", "HEARTBEAT"):
            good.append(m)
    assert good == []


def test_a_real_px4_flight_comes_out_as_the_same_state_sequence(shared_data):
    pyulog = pytest.importorskip("pyulog")
    ulog = pyulog.ULog(str(shared_data / "px4_sample_log_small.ulg"),
                       ["vehicle_local_position", "vehicle_attitude"])
    lp = next(d for d in ulog.data_list if d.name == "vehicle_local_position").data
    att = next(d for d in ulog.data_list if d.name == "vehicle_attitude").data
    q = np.stack([att[f"q[{i}]"] for i in range(4)], axis=1)
    # attitude quaternion (w, x, y, z) of FRD in NED -> Euler
    w, x, y, z = q.T
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1, 1))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    n = min(200, len(lp["timestamp"]))
    sink = Sink()
    tx = mavlink2.MAVLink(sink, srcSystem=1, srcComponent=1)
    expected = []
    for i in range(n):
        j = min(np.searchsorted(att["timestamp"], lp["timestamp"][i]), len(yaw) - 1)
        tx.local_position_ned_send(int(lp["timestamp"][i] // 1000), lp["x"][i], lp["y"][i],
                                   lp["z"][i], lp["vx"][i], lp["vy"][i], lp["vz"][i])
        tx.attitude_send(int(att["timestamp"][j] // 1000), roll[j], pitch[j], yaw[j], 0, 0, 0)
        expected.append((lp["y"][i], lp["x"][i], -lp["z"][i], math.pi / 2 - yaw[j]))
    rx = mavlink2.MAVLink(None)
    msgs = rx.parse_buffer(sink.data)
    states, pos = [], None
    for msg in msgs:  # what the bridge does with each message
        if msg.get_type() == "LOCAL_POSITION_NED":
            pos = msg
        elif msg.get_type() == "ATTITUDE" and pos is not None:
            states.append(core.vehicle_state(0, len(states), (pos.x, pos.y, pos.z),
                                             (pos.vx, pos.vy, pos.vz), msg.roll, msg.pitch,
                                             msg.yaw, msg.yawspeed, True, "X"))
    assert len(states) == n
    for s, (e, nn, u, yaw_enu) in zip(states, expected, strict=True):
        assert s.position_enu_m == pytest.approx((e, nn, u), abs=1e-4)
        assert math.cos(s.yaw_rad - yaw_enu) == pytest.approx(1.0, abs=1e-6)
