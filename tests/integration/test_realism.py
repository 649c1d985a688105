"""The realism profile, factor by factor, on the real pybullet sim: each test fails when
its factor is off or wrong."""

from __future__ import annotations

import math

import numpy as np
import pybullet as pb
import pytest

from foam_common.config import ConfigError, load_config
from foam_common.messages import VelocityCommand
from foam_common.sectors import focal_px
from services.lidar.core import LidarCore, perceive_scan
from sim.episode import Episode
from sim.worlds import Box, Cylinder, Mover, World

pytestmark = pytest.mark.integration


def config(*overrides: str):
    return load_config(overrides=["sim.pixel_noise=0", "sim.lidar_noise_m=0", *overrides],
                       env={})


def field(*cylinders: Cylinder, boxes: tuple[Box, ...] = (), movers: tuple[Mover, ...] = ()
          ) -> World:
    return World("field", 0, (0.0, 0.0), 0.0, (100.0, 0.0), 2.0, tuple(cylinders), boxes,
                 movers=movers, bounds_m=(-20, -20, 120, 20))


def hold(ep: Episode, speed: float = 0.0, yaw: float = 0.0) -> None:
    ep.apply(VelocityCommand(ep.stamp_ns, 1, ep.stamp_ns, speed, 0.0, yaw, 2.0, False))


def launch(ep: Episode, speed: float, yaw_rate: float = 0.0) -> None:
    """The vehicle already flying along +x at ``speed`` (turning at ``yaw_rate``)."""
    pb.resetBaseVelocity(ep.quad.body, [speed, 0, 0], [0, 0, yaw_rate],
                         physicsClientId=ep.scene.cid)
    ep.quad.read()


def test_each_factor_switches_alone_and_the_default_is_the_ideal_world():
    ideal = Episode(field(), config())
    try:
        assert ideal.config.sim.realism == "ideal"
        assert ideal.wind is ideal.estimate is ideal.delivery is ideal.camera.effects is None
        assert not ideal.lidar_rotates and ideal.lidar.returns is None
    finally:
        ideal.close()
    one = Episode(field(), config("realism.wind=true"))
    try:
        assert one.wind is not None and one.estimate is None and not one.lidar_rotates
    finally:
        one.close()
    every = Episode(field(), config("sim.realism=vehicle", "realism.wind=false"))
    try:
        assert every.wind is None and every.estimate is not None and every.lidar_rotates
        assert every.camera.effects is not None and every.delivery is not None
    finally:
        every.close()


@pytest.mark.parametrize("setting", ["realism.camera_drop=0.9", "realism.glitch_m=-1",
                                     "realism.camera_exposure_s=0.5"])
def test_a_realism_setting_outside_its_physical_range_is_refused(setting):
    with pytest.raises(ConfigError, match=setting.split("=")[0]):
        load_config(overrides=[setting], env={})


def test_a_rotating_lidar_skews_a_wall_and_the_lidar_core_puts_it_back():
    # GIVEN a wall 8 m ahead across the way, the vehicle already at 8 m/s towards it
    wall = Box(8.0, 0.0, 0.2, 12.0, 4.0)
    ep = Episode(field(boxes=(wall,)), config("realism.lidar_rotation=true"))
    try:
        launch(ep, 8.0)
        states, scans = [], []
        for _ in range(5):  # the first turn begins at tick 0, is delivered at tick 4
            _, scan = ep.sensors()
            if scan is not None:
                scans.append(scan)
            states.append(ep.state())
            hold(ep, 8.0)
            ep.advance()
        scan = scans[0]
        # THEN the turn says when it was taken: clockwise over 0.1 s, stamped at its start
        assert scan.time_increment_s == pytest.approx(-0.1 / 920)
        assert scan.stamp_ns == 0
        core = LidarCore(ep.config.lidar, ep.config.sectors)
        occ = perceive_scan(core, scan, states)
        # AND de-skewed with the states, its returns lie on the wall's face (x = 7.9)
        # placed with the pose at the turn's end (the occupancy's stamp)
        t_ref = occ.stamp_ns / 1e9
        x_ref = float(np.interp(t_ref, [s.stamp_ns / 1e9 for s in states],
                                [s.position_enu_m[0] for s in states]))
        r = np.asarray(occ.polar_range_m, np.float64)
        b = -math.pi + (np.arange(r.size) + 0.5) * 2 * math.pi / r.size
        ahead = np.isfinite(r) & (np.abs(b) < math.radians(20))
        x = x_ref + r[ahead] * np.cos(b[ahead])
        assert np.abs(x - 7.9).max() < 0.1
        # ... where the ranges as taken, placed at the turn's start, smear it by metres
        raw = np.asarray(scan.ranges_m, np.float64)
        ang = -math.pi + 2 * math.pi / 920 * np.arange(920)
        front = np.isfinite(raw) & (np.abs(ang) < math.radians(20))
        assert np.abs(raw[front] * np.cos(ang[front]) - 7.9).max() > 0.3
    finally:
        ep.close()


def test_a_turn_taken_while_yawing_sees_no_free_space_through_the_walls():
    # GIVEN walls all round 6 m away, the vehicle yawing at 2 rad/s: the de-skewed turn
    # leaves bearings at its seam that no beam looked along
    walls = (Box(6.2, 0.0, 0.4, 13.0, 4.0), Box(-6.2, 0.0, 0.4, 13.0, 4.0),
             Box(0.0, 6.2, 13.0, 0.4, 4.0), Box(0.0, -6.2, 13.0, 0.4, 4.0))
    ep = Episode(field(boxes=walls), config("realism.lidar_rotation=true"))
    try:
        launch(ep, 0.0, yaw_rate=2.0)
        states, scans = [], []
        for _ in range(5):
            _, scan = ep.sensors()
            if scan is not None:
                scans.append(scan)
            states.append(ep.state())
            hold(ep, 0.0, ep.truth().yaw_rad + 0.5)
            ep.advance()
        occ = perceive_scan(LidarCore(ep.config.lidar, ep.config.sectors), scans[0], states)
        r = np.asarray(occ.polar_range_m, np.float64)
        seen = np.minimum(r, np.asarray(occ.polar_seen_m, np.float64))
        # THEN there is such a seam (bins without a return) ...
        assert (~np.isfinite(r)).sum() >= 5
        # ... and no bearing reads as seen free beyond the walls (at most 6 * sqrt 2 m)
        assert seen.max() < 8.7
    finally:
        ep.close()


def test_a_mover_is_where_it_is_in_each_scan():
    # GIVEN a walker crossing 6 m ahead at 1.5 m/s
    walker = Mover("walker", 6.0, -4.0, 6.0, 4.0, 1.5, 0.25, height_m=2.5)
    ep = Episode(field(movers=(walker,)), config())
    try:
        seen = []
        for _ in range(60):
            _, scan = ep.sensors()
            if scan is not None:
                r = np.asarray(scan.ranges_m, np.float64)
                ang = -math.pi + 2 * math.pi / r.size * np.arange(r.size)
                hit = np.isfinite(r) & (r < 20)
                y = (r[hit] * np.sin(ang[hit])).mean()
                seen.append((ep.time_ns / 1e9, y))
            hold(ep)
            ep.advance()
        # THEN the scans follow it across the way, the centre of its face within its radius
        for t_s, y in seen:
            assert abs(y - walker.position(t_s)[1]) < 0.3
        assert seen[-1][1] - seen[0][1] > 2.0
    finally:
        ep.close()


def test_hitting_a_mover_is_its_own_outcome():
    walker = Mover("walker", 0.0, -3.0, 0.0, 3.0, 1.5, 0.3, height_m=2.5, phase_m=1.0)
    ep = Episode(field(movers=(walker,)), config())
    try:
        while not ep.outcome:
            hold(ep)  # hovering in its way: it walks into the vehicle
            ep.advance()
            assert ep.time_ns < 10 * 1e9
        assert ep.outcome == "mover-collision" and ep.collided_with == "mover 0 (walker)"
    finally:
        ep.close()


def sharpness(img: np.ndarray) -> float:
    import cv2

    return float(cv2.Laplacian(img, cv2.CV_64F).var())


def yawing_frame(*overrides: str) -> np.ndarray:
    """A frame of a textured pole 4 m ahead while the vehicle yaws at 3 rad/s."""
    pole = Cylinder(4.0, 0.0, 0.3, 6.0, "bark")
    ep = Episode(field(pole), config("sim.camera_resolution=320x240", *overrides))
    try:
        launch(ep, 0.0, 3.0)
        return ep.camera.render(ep.quad)
    finally:
        ep.close()


def test_blur_smears_a_frame_along_its_motion():
    sharp, blurred = yawing_frame(), yawing_frame("realism.camera_blur=true",
                                                  "realism.camera_exposure_s=0.02")
    assert sharpness(blurred) < 0.7 * sharpness(sharp)


def edge_columns(img: np.ndarray) -> tuple[float, float]:
    """The pole's left edge against the sky, in the top rows and just above the horizon."""
    def edge(rows: np.ndarray) -> float:
        dark = (rows.mean(axis=0) < 110).astype(float)  # the bark against the sky
        return float(np.flatnonzero(dark)[0])
    return edge(img[10:30]), edge(img[95:115])


def test_a_rolling_shutter_slants_a_vertical_edge_while_yawing():
    still = edge_columns(yawing_frame())
    rolling = edge_columns(yawing_frame("realism.camera_rolling_shutter=true",
                                        "realism.camera_readout_s=0.03"))
    # THEN the rows read later see the pole moved on: left yaw moves the scene right, and
    # the rows above the horizon, read 11 ms after the top ones, by about f * w * dt px
    expected = focal_px(320, math.pi / 2) * 3.0 * 0.03 * (85 / 239)
    slant = (rolling[1] - rolling[0]) - (still[1] - still[0])
    assert slant == pytest.approx(expected, rel=0.5)


def test_late_frames_keep_their_capture_stamp_and_some_never_come():
    ep = Episode(field(Cylinder(5.0, 0.0, 0.3)),
                 config("realism.camera_delivery=true", "realism.camera_delay_s=0.06",
                        "realism.camera_drop=0.1"))
    try:
        lags, n = [], 300
        for _ in range(n):
            image, _ = ep.sensors()
            if image is not None:
                lags.append(ep.stamp_ns - image.stamp_ns)
            hold(ep)
            ep.advance()
        # THEN each frame arrives two ticks (66.7 ms) after its capture, stamped at it
        assert set(lags) == {2 * ep.control_ns}
        # AND about a tenth never arrives
        assert 0.05 * n < ep.delivery.dropped < 0.18 * n
        assert len(lags) == n - 2 - ep.delivery.dropped
    finally:
        ep.close()


def test_the_auto_exposure_lags_the_light():
    ep = Episode(field(Cylinder(40.0, 6.0, 0.3)),
                 config("realism.camera_auto_exposure=true", "realism.camera_light_contrast=0.6",
                        "realism.camera_exposure_tau_s=0.5"))
    try:
        launch(ep, 8.0)
        means = []
        for _ in range(90):
            image, _ = ep.sensors()
            means.append(float(image.to_array().mean()))
            hold(ep, 8.0)
            ep.advance()
        # THEN flying through sun and shade the frames' brightness swings, then recovers
        assert max(means) - min(means) > 15
    finally:
        ep.close()


def test_the_planner_gets_a_delayed_estimate_with_errors_and_steps():
    ep = Episode(field(), config("realism.state_estimate=true", "realism.glitch_every_s=2",
                                 "realism.glitch_s=1", "realism.yaw_bias_sigma_deg=3"))
    try:
        errors, yaw_err = [], []
        for _ in range(30 * 20):
            truth, est = ep.truth(), ep.state()
            assert est is ep.state()  # one estimate per tick
            # delayed by a tick (30 ms), stamped when it was valid
            assert est.stamp_ns == max(0, truth.stamp_ns - ep.control_ns)
            errors.append(math.dist(est.position_enu_m[:2], truth.position_enu_m[:2]))
            yaw_err.append(est.yaw_rad - truth.yaw_rad)
            hold(ep)
            ep.advance()
        assert ep.estimate.steps >= 6  # glitches begun and ended
        assert 0.05 < float(np.median(errors)) < 2.0
        assert abs(float(np.median(yaw_err))) == pytest.approx(abs(ep.estimate.yaw_bias),
                                                                 abs=0.01)
    finally:
        ep.close()


def test_the_estimates_velocity_and_attitude_errors_wander_smoothly():
    # GIVEN the estimate with large velocity and attitude errors, the vehicle hovering
    ep = Episode(field(), config("realism.state_estimate=true", "realism.glitch_m=0",
                                 "realism.attitude_sigma_deg=2", "realism.yaw_bias_sigma_deg=0",
                                 "realism.velocity_sigma_m_s=0.5"))
    try:
        truths, yaw_err, vx_err = {}, [], []
        for _ in range(30 * 30):
            truths[ep.stamp_ns] = ep.truth()
            est = ep.state()
            valid = truths[est.stamp_ns]  # the truth the delayed estimate is of
            yaw_err.append(est.yaw_rad - valid.yaw_rad)
            vx_err.append(est.velocity_enu_m_s[0] - valid.velocity_enu_m_s[0])
            hold(ep)
            ep.advance()
        for err, sigma in ((np.degrees(yaw_err), 2.0), (np.array(vx_err), 0.5)):
            # THEN from one state to the next the error barely moves (white noise of that
            # sigma would jump 1.4 sigma), yet over the flight it spans its sigma
            assert float(np.std(np.diff(err))) < 0.4 * sigma
            assert 0.3 * sigma < float(np.std(err)) < 2.0 * sigma
    finally:
        ep.close()


def test_wind_pushes_the_vehicle_until_its_velocity_loop_leans_into_it():
    ep = Episode(field(), config("realism.wind=true", "realism.wind_mean_m_s=6",
                                 "realism.wind_gust_sigma_m_s=0"))
    calm = Episode(field(), config())
    try:
        for e in (ep, calm):
            for _ in range(30 * 6):
                hold(e)
                e.advance()
        tilt = math.hypot(ep.quad.roll, ep.quad.pitch)
        # THEN the calm vehicle hovers level, the one in the wind leans into it
        assert math.hypot(calm.quad.roll, calm.quad.pitch) < math.radians(0.5)
        assert tilt > math.radians(0.5)
        lean = np.array([math.sin(ep.quad.pitch), -math.sin(ep.quad.roll)])  # FLU tilt
        wind = ep.wind.mean[:2] / np.hypot(*ep.wind.mean[:2])
        yaw = ep.quad.yaw
        lean_enu = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
                            ) @ lean
        assert float(lean_enu @ wind) < 0  # into the wind, against its push
    finally:
        ep.close()
        calm.close()


def test_the_lidar_reaches_less_far_on_dark_surfaces_and_at_grazing_incidence():
    # GIVEN a white pole 25 m ahead, a dark one (bark) 25 m to the left, and a wall
    # along the way on the right that the beams meet at grazing incidence far ahead
    world = field(Cylinder(25.0, 0.0, 0.3, 6.0, "stripes"), Cylinder(0.0, 25.0, 0.3, 6.0),
                  boxes=(Box(20.0, -1.5, 40.0, 0.2, 4.0),))
    ep = Episode(world, config("realism.lidar_returns=true"))
    try:
        r = np.asarray(ep.lidar.scan(ep.quad), np.float64)
        ang = -math.pi + 2 * math.pi / r.size * np.arange(r.size)

        def at(deg: float) -> float:
            return float(r[np.argmin(np.abs(ang - math.radians(deg)))])

        assert at(0.0) == pytest.approx(24.7, abs=0.15)  # white: within its reach
        assert math.isinf(at(90.0))  # bark at 25 m: beyond its reach
        assert at(-90.0) == pytest.approx(1.4, abs=0.1)  # the wall, head on
        assert math.isinf(at(-8.0))  # 10 m along the wall, at 82 deg incidence: nothing
        # AND what comes back is quantised to the resolution
        finite = r[np.isfinite(r)]
        assert np.allclose(finite / 0.03, np.round(finite / 0.03), atol=1e-3)
    finally:
        ep.close()
