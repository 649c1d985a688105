"""`foam doctor`'s conclusions: the thresholds, and that each advice fixes what it names."""

from __future__ import annotations

import math

import numpy as np
import pytest

from foam_cli import doctor_checks as dc
from services.lidar.rplidar import turn_to_ranges
from services.mavlink_bridge import core as mc
from sim.autopilot import DEFAULT_PARAMS


@pytest.mark.parametrize("kind", ["px4", "ardupilot"])
def test_parameter_values_survive_each_autopilots_encoding(kind):
    for value, ptype in DEFAULT_PARAMS[kind].values():
        wire = mc.encode_param(kind, value, ptype)
        assert mc.decode_param(kind, wire, ptype) == pytest.approx(value)
    # PX4 sends an integer's bytes: 921600 read as a plain float would be ~1.3e-39
    assert mc.encode_param("px4", 921600, 6) != 921600.0
    assert mc.encode_param("ardupilot", 921, 6) == 921.0


def by_name(checks):
    return {c.name: c for c in checks}


@pytest.mark.parametrize("kind", ["px4", "ardupilot"])
def test_the_firmware_defaults_over_udp_pass(kind):
    params = {k: v for k, (v, _) in DEFAULT_PARAMS[kind].items()}
    checks = dc.param_checks(kind, params, serial=False, baud=921600, speed_m_s=4.5)
    assert not [c for c in checks if c.status == dc.FAIL]


def test_px4_offboard_loss_too_long_fails_with_the_distance_flown():
    c = by_name(dc.param_checks("px4", {"COM_OF_LOSS_T": 10.0, "COM_OBL_RC_ACT": 0,
                                        "MAV_1_CONFIG": 102, "SER_TEL2_BAUD": 921600,
                                        "EKF2_HGT_REF": 0}, serial=True, baud=921600,
                                speed_m_s=4.5))
    assert c["COM_OF_LOSS_T"].status == dc.FAIL and "45 m" in c["COM_OF_LOSS_T"].advice
    assert c["SER_TEL2_BAUD"].status == dc.OK
    assert c["EKF2_HGT_REF"].status == dc.OK


def test_px4_a_dropping_loss_action_and_a_baud_mismatch_fail():
    c = by_name(dc.param_checks("px4", {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 7,
                                        "MAV_1_CONFIG": 102, "SER_TEL2_BAUD": 57600,
                                        "EKF2_HGT_REF": 1}, serial=True, baud=921600,
                                speed_m_s=4.5))
    assert c["COM_OBL_RC_ACT"].status == dc.FAIL and "Disarm" in c["COM_OBL_RC_ACT"].measured
    assert c["SER_TEL2_BAUD"].status == dc.FAIL
    assert "SER_TEL2_BAUD = 921600" in c["SER_TEL2_BAUD"].advice
    assert c["EKF2_HGT_REF"].status == dc.WARN


def test_ardupilot_default_serial2_baud_fails_against_the_bridges_921600():
    # ArduCopter's SERIAL2_BAUD default is 57 (57600): the first bring-up trap on a serial link
    c = by_name(dc.param_checks("ardupilot", {k: v for k, (v, _) in
                                              DEFAULT_PARAMS["ardupilot"].items()},
                                serial=True, baud=921600, speed_m_s=4.5))
    assert c["SERIAL2_BAUD"].status == dc.FAIL and "SERIAL2_BAUD = 921" in c["SERIAL2_BAUD"].advice
    assert c["SERIAL2_PROTOCOL"].status == dc.OK


def test_a_parameter_without_an_answer_fails():
    c = dc.param_checks("ardupilot", {"GUID_TIMEOUT": 3.0}, serial=False, baud=921600,
                        speed_m_s=4.5)
    assert {x.name for x in c if x.status == dc.FAIL} == {"SERIAL2_PROTOCOL", "SERIAL2_BAUD",
                                                         "EK3_SRC1_POSZ"}


def test_no_position_fails_and_slow_telemetry_warns_then_fails():
    att, pos = dc.telemetry_checks(50.0, 0.0, 50.0, 0.3, "px4")
    assert att.status == dc.OK and pos.status == dc.FAIL
    assert dc.telemetry_checks(20.0, 20.0, 50.0, 0.3, "px4")[0].status == dc.WARN
    assert dc.telemetry_checks(5.0, 5.0, 50.0, 0.3, "px4")[1].status == dc.FAIL


def test_heartbeat_advice_tells_wrong_baud_from_silence():
    silent = dc.heartbeat_check(None, 0, "", False, 0, 3.0, 0, "/dev/ttyTHS1", 921600)
    noisy = dc.heartbeat_check(None, 0, "", False, 0, 3.0, 500, "/dev/ttyTHS1", 921600)
    assert silent.status == noisy.status == dc.FAIL
    assert "wiring" in silent.advice and "baud is wrong" in noisy.advice
    assert dc.heartbeat_check("px4", 1, "POSCTL", False, 1, 3, 0, "x", 1).status == dc.WARN


def nearest_bearing_deg(turn, mount_yaw_deg, upside_down):
    _, inc, ranges = turn_to_ranges(turn, mount_yaw_deg, upside_down=upside_down)
    return dc.wrap_deg(math.degrees(int(np.argmin(ranges)) * inc)), float(ranges.min())


def device_turn(object_cw_deg):
    """A device turn: 1 m at ``object_cw_deg`` (its own clockwise angle), 5 m elsewhere."""
    return [(a, 1.0 if abs(dc.wrap_deg(a - object_cw_deg)) < 2 else 5.0)
            for a in np.arange(0.0, 360.0, 0.5)]


def test_a_turned_mount_gets_the_mount_yaw_that_fixes_it():
    # GIVEN a lidar whose 0 mark points 40 deg to the right, configured as if at the nose
    turn = device_turn(40.0)  # an object at the nose is at +40 clockwise on the device
    bearing, rng = nearest_bearing_deg(turn, 0.0, False)
    c = dc.orientation_check("nose", bearing, rng, 0.0, False)
    assert c.status == dc.FAIL
    fixed = float(c.advice.split("lidar.mount_yaw_deg = ")[1].split()[0])
    # THEN the advised setting puts the object at the nose
    assert dc.orientation_check("nose", *nearest_bearing_deg(turn, fixed, False), fixed,
                                False).status == dc.OK


def test_a_mirrored_scan_is_caught_at_the_left_and_upside_down_fixes_it():
    turn = device_turn(90.0)  # upside down: an object on the left reads clockwise +90
    bearing, rng = nearest_bearing_deg(turn, 0.0, False)
    c = dc.orientation_check("left", bearing, rng, 0.0, False)
    assert c.status == dc.FAIL and "lidar.upside_down = true" in c.advice
    assert dc.orientation_check("nose", *nearest_bearing_deg(device_turn(0.0), 0.0, False), 0.0,
                                False).status == dc.OK  # the nose alone cannot tell
    assert dc.orientation_check("left", *nearest_bearing_deg(turn, 0.0, True), 0.0,
                                True).status == dc.OK


def test_nothing_held_close_fails():
    assert dc.orientation_check("nose", 0.0, 4.0, 0.0, False).status == dc.FAIL


def test_field_of_view_from_a_target_inverts_the_pinhole():
    w, f = 640, 320.0 / math.tan(math.radians(35))  # a 70 deg camera
    x0, width, dist = -0.3, 1.2, 2.5
    left, right = w / 2 + f * x0 / dist, w / 2 + f * (x0 + width) / dist
    assert dc.hfov_from_target(width, dist, left, right, w) == pytest.approx(70.0)
    assert dc.fov_check(70.0, 90.0).status == dc.FAIL
    assert dc.fov_check(88.0, 90.0).status == dc.OK
    with pytest.raises(ValueError):
        dc.hfov_from_target(1.0, 1.0, 300, 200, w)


def test_clock_offsets_and_sim_time():
    assert dc.clock_check("state", 1.2).status == dc.OK
    assert dc.clock_check("state", -30).status == dc.WARN
    assert dc.clock_check("state", 250).status == dc.FAIL
    assert dc.clock_check("state", 1.7e12).status == dc.OK  # lockstep sim time: not compared


def test_camera_judgement():
    good = by_name(dc.camera_checks(60, 640, 480, (640, 480), 29.5, 30.0, 0.3, 120, 0.01, 0.02,
                                    250, 27, "auto"))
    assert all(c.status == dc.OK for c in good.values())
    bad = by_name(dc.camera_checks(60, 320, 240, (640, 480), 4.0, 30.0, 0.3, 250, 0.9, 0.0, 5,
                                   27, "auto"))
    assert bad["resolution"].status == dc.WARN
    assert bad["frame rate"].status == dc.FAIL
    assert bad["exposure"].status == dc.FAIL and bad["corners"].status == dc.FAIL
