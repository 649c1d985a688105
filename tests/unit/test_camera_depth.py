"""The metric camera: depth from parallax over known motion (services/camera/depth.py)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from foam_common.config import load_config
from foam_common.frames import Pose
from services.camera.core import CameraCore
from services.camera.depth import (
    DepthSettings,
    camera_matrix_enu,
    feature_depths,
    polar_profile,
)

W, H, HFOV = 640, 480, math.radians(90)
F = (W / 2) / math.tan(HFOV / 2)
S = DepthSettings(focal_px=F, cx_px=(W - 1) / 2, cy_px=(H - 1) / 2, noise_px=0.5,
                  max_rel_error=0.15, consistency_px=1.5, obstacle_band_m=0.6,
                  ground_margin_m=0.3,
                  seen_below_rad=math.radians(12), seen_above_rad=math.radians(15))


def project(points: np.ndarray, pose: Pose) -> np.ndarray:
    rel = (points - pose.position_enu_m) @ camera_matrix_enu(pose)  # R^T p, row-wise
    return np.stack([S.cx_px + F * rel[:, 0] / rel[:, 2], S.cy_px + F * rel[:, 1] / rel[:, 2]],
                    axis=1)


def flight(points: np.ndarray, x_now: float, baseline_m: float, pitch_error_rad: float = 0.0,
           altitude_m: float = 2.0) -> tuple:
    now = Pose(0, np.array([x_now, 0.0, altitude_m]), 0.0, 0.0, 0.0)
    mid = Pose(0, np.array([x_now - baseline_m / 2, 0.0, altitude_m]), 0.0, 0.0, 0.0)
    old = Pose(0, np.array([x_now - baseline_m, 0.0, altitude_m]), 0.0, 0.0, 0.0)
    px = [project(points, p) for p in (now, old, mid)]
    # what the vehicle believes the old frame's attitude was (a late, extrapolated state)
    old_believed = Pose(0, old.position_enu_m, 0.0, pitch_error_rad, 0.0)
    n = len(points)

    def rep(p: Pose) -> tuple[np.ndarray, np.ndarray]:
        return np.repeat(camera_matrix_enu(p)[None], n, 0), np.repeat(p.position_enu_m[None], n, 0)

    r_old, c_old = rep(old_believed)
    r_mid, c_mid = rep(mid)
    return px, now, r_old, c_old, r_mid, c_mid


def scene(rng: np.random.Generator, n: int = 200) -> np.ndarray:
    """Points on trunks and the ground ahead, spread over the view."""
    bearing = rng.uniform(-0.7, 0.7, n)
    rng_m = rng.uniform(3.0, 15.0, n)
    z = rng.uniform(1.0, 3.0, n)
    return np.stack([10 + rng_m * np.cos(bearing), rng_m * np.sin(bearing), z], axis=1)


def test_features_off_the_focus_of_expansion_get_their_range():
    rng = np.random.default_rng(0)
    pts = scene(rng)
    px, now, r_old, c_old, r_mid, c_mid = flight(pts, 10.0, 1.2)
    fd = feature_depths(px[0], px[1], px[2], now, r_old, c_old, r_mid, c_mid, S)
    true = np.linalg.norm(pts - now.position_enu_m, axis=1)
    assert fd.metric.mean() > 0.5
    np.testing.assert_allclose(fd.range_m[fd.metric], true[fd.metric], rtol=1e-6)
    # the lower bound never exceeds the truth
    assert (fd.lower_bound_m[fd.consistent] <= true[fd.consistent] + 1e-9).all()
    # obstacles: metric and within 0.6 m of the camera's height (2 m)
    np.testing.assert_array_equal(fd.obstacle, fd.metric & (np.abs(pts[:, 2] - 2.0) <= 0.6))


def test_the_ground_is_no_obstacle_however_wide_the_band():
    # flying 1 m up with a 1.5 m band: the ground ahead lies inside the band; it is ranged
    # but must not become a wall, while a trunk's bark at 0.4 m and 1.8 m is an obstacle
    rng = np.random.default_rng(1)
    n = 60
    bearing = rng.uniform(-0.6, 0.6, n)
    rng_m = rng.uniform(5.0, 12.0, n)
    ground = np.stack([10 + rng_m * np.cos(bearing), rng_m * np.sin(bearing), np.zeros(n)], 1)
    bark = np.array([[16.0, 3.0, 0.4], [16.0, 3.0, 1.8], [18.0, -4.0, 0.8]])
    pts = np.concatenate([ground, bark])
    px, now, r_old, c_old, r_mid, c_mid = flight(pts, 10.0, 1.2, altitude_m=1.0)
    wide = dataclasses.replace(S, obstacle_band_m=1.5)
    fd = feature_depths(px[0], px[1], px[2], now, r_old, c_old, r_mid, c_mid, wide)
    assert fd.metric[:n].sum() > n // 2  # the ground is ranged ...
    assert not fd.obstacle[:n].any()  # ... and is no obstacle
    assert fd.obstacle[n:].all()
    # without the margin the same ranges make the ground an obstacle
    bare = dataclasses.replace(wide, ground_margin_m=-np.inf)
    fd = feature_depths(px[0], px[1], px[2], now, r_old, c_old, r_mid, c_mid, bare)
    assert fd.obstacle[:n].sum() > n // 2


def test_a_feature_at_the_focus_of_expansion_is_only_a_lower_bound():
    pts = np.array([[20.0, 0.5, 2.0], [20.0, 6.0, 2.0]])  # 3 deg off the motion, and 31 deg
    px, now, r_old, c_old, r_mid, c_mid = flight(pts, 10.0, 1.0)
    fd = feature_depths(px[0], px[1], px[2], now, r_old, c_old, r_mid, c_mid, S)
    assert not fd.metric[0] and fd.consistent[0]
    assert 0 < fd.lower_bound_m[0] < 10.0  # free at least a little way, never past the truth
    assert fd.metric[1]


def test_a_pitch_error_of_the_old_frame_is_taken_out_by_the_epipolar_fit():
    rng = np.random.default_rng(1)
    pts = scene(rng, 300)
    px, now, r_old, c_old, r_mid, c_mid = flight(pts, 10.0, 1.2, math.radians(2.0))
    true = np.linalg.norm(pts - now.position_enu_m, axis=1)
    raw = feature_depths(px[0], px[1], px[2], now, r_old, c_old, r_mid, c_mid, S)
    group = np.full(len(pts), 2)  # the old frame is two back, the mid frame one
    fixed = feature_depths(px[0], px[1], px[2], now, r_old, c_old, r_mid, c_mid, S,
                           old_group=group, mid_group=group // 2)
    err_raw = np.abs(raw.range_m[raw.metric] / true[raw.metric] - 1)
    err_fixed = np.abs(fixed.range_m[fixed.metric] / true[fixed.metric] - 1)
    assert fixed.metric.sum() > raw.metric.sum() or np.median(err_raw) > 0.1
    assert np.median(err_fixed) < 0.02


def test_a_feature_that_slid_is_inconsistent():
    rng = np.random.default_rng(2)
    pts = scene(rng, 100)
    px, now, r_old, c_old, r_mid, c_mid = flight(pts, 10.0, 1.2)
    px[2][:10] += 6.0  # mid-frame positions off by 6 px (an LK mismatch)
    fd = feature_depths(px[0], px[1], px[2], now, r_old, c_old, r_mid, c_mid, S)
    assert not fd.metric[:10].any()


def test_the_profile_sees_obstacles_and_no_view_outside_the_field():
    pts = np.array([[15.0, 1.0, 2.0], [15.0, 1.5, 2.1], [25.0, -3.0, 0.0]])
    px, now, r_old, c_old, r_mid, c_mid = flight(pts, 10.0, 1.5)
    fd = feature_depths(px[0], px[1], px[2], now, r_old, c_old, r_mid, c_mid, S)
    near, seen = polar_profile(fd, S, 360, HFOV)
    b = int(np.floor((math.atan2(1.0, 5.0) + math.pi) / (2 * math.pi) * 360))
    assert near[b] == pytest.approx(math.hypot(5, 1) * (1 - fd.rel_error[0]), rel=1e-3)
    assert np.isinf(near).sum() >= 357
    behind = int(np.floor((math.pi * 0.9 + math.pi) / (2 * math.pi) * 360))
    assert seen[behind] == 0 and near[behind] == np.inf


def test_the_core_publishes_a_profile_with_poses_and_eq1_alone_without():
    full = load_config(overrides=["camera.mode=foam"], env={})
    cfg = full.camera
    rng = np.random.default_rng(5)
    base = rng.integers(0, 255, (H // 8, W // 8)).astype(np.uint8)
    tex = np.kron(base, np.ones((8, 8), np.uint8))
    metric, plain = CameraCore(cfg, full.sectors), CameraCore(cfg, full.sectors)
    for k in range(10):
        frame = np.roll(tex, 2 * k, axis=1)  # a sideways slide: parallax everywhere
        pose = Pose(k * 33_333_333, np.array([0.0, -0.1 * k, 2.0]), 0.0, 0.0, 0.0)
        a = metric.process(frame, k * 33_333_333, pose=pose)
        b = plain.process(frame, k * 33_333_333)
    assert a.polar_range_m is not None and a.depth_confidence is not None
    assert b.polar_range_m is None and b.depth_confidence is None
    assert a.occupancy == b.occupancy  # eq. 1 is untouched by the depth
    assert metric.process(frame, 11 * 33_333_333) is None  # the same frame again: frozen
    assert metric.frozen_frames == 1
    # AND one pixel changed where the cheap sample does not look is a new frame
    nudged = frame.copy()
    nudged[0, 1] ^= 1
    assert metric.process(nudged, 12 * 33_333_333) is not None
    assert metric.frozen_frames == 1


def test_a_patch_at_the_focus_of_expansion_is_ranged_by_its_looming():
    # GIVEN a textured patch 0.6 m across dead ahead at 6 m, the camera 1.2 m nearer now
    rng = np.random.default_rng(4)
    pts = np.stack([np.full(40, 16.0), rng.uniform(-0.3, 0.3, 40),
                    2.0 + rng.uniform(-0.3, 0.3, 40)], axis=1)
    px, now, r_old, c_old, r_mid, c_mid = flight(pts, 10.0, 1.2)
    plain = feature_depths(px[0], px[1], px[2], now, r_old, c_old, r_mid, c_mid, S)
    group = np.full(len(pts), 2)
    loom = feature_depths(px[0], px[1], px[2], now, r_old, c_old, r_mid, c_mid, S,
                          old_group=group, mid_group=group // 2)
    true = np.linalg.norm(pts - now.position_enu_m, axis=1)
    # THEN parallax alone ranges few of them, the looming most, to a few per cent
    assert loom.metric.sum() > plain.metric.sum() + 10
    np.testing.assert_allclose(loom.range_m[loom.metric], true[loom.metric], rtol=0.05)


def test_the_rotation_fits_of_several_old_frames_at_once_equal_each_fitted_alone():
    # GIVEN features from three old frames, each with its own attitude error, and a frame
    # with too few features to fit
    from services.camera.depth import MIN_FEATURES_FOR_ROTATION, refine_rotations
    rng = np.random.default_rng(3)
    n = 120
    d1 = rng.normal(size=(n, 3))
    d1 /= np.linalg.norm(d1, axis=1, keepdims=True)
    group = np.repeat([2, 5, 8], n // 3)
    group[:MIN_FEATURES_FOR_ROTATION - 1] = 3  # too few: keeps the attitude's
    b = np.array([-0.3, 0.0, 0.0]) * group[:, None] / 8 + rng.normal(size=(n, 3)) * 0.01
    error = {2: [0.01, 0, 0], 3: [0, 0, 0.02], 5: [0, -0.02, 0], 8: [0, 0, 0.03]}
    w_true = np.array([error[g] for g in group])
    d0 = d1 - np.cross(w_true, d1) + rng.normal(size=(n, 3)) * 1e-4
    # WHEN all are fitted together
    together = refine_rotations(d1, d0, b, group)
    # THEN each frame's fit is the one it gets alone, and the small frame gets none
    for g in (2, 5, 8):
        sel = group == g
        alone = refine_rotations(d1[sel], d0[sel], b[sel], group[sel])
        np.testing.assert_allclose(together[sel], alone, atol=1e-12)
        assert np.abs(together[sel][0] - error[g]).max() < 0.003
    assert not together[group == 3].any()
