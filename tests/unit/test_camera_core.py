"""Camera core, GIVEN / WHEN / THEN from eq. 1 and the LK tracking."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from foam_common.config import load_config
from foam_common.sectors import focal_px, sector_of_column
from services.camera.core import CameraCore

W, H = 640, 480


def texture(seed: int = 0, w: int = W + 200, h: int = H + 200) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = (rng.random((h // 8, w // 8)) * 255).astype(np.uint8)
    return cv2.GaussianBlur(cv2.resize(img, (w, h), interpolation=cv2.INTER_NEAREST), (0, 0), 1.5)


def core(*overrides: str) -> CameraCore:
    cfg = load_config(overrides=list(overrides), env={})
    return CameraCore(cfg.camera, cfg.sectors)


def run_shift(c: CameraCore, dx: float, dy: float, frames: int = 6, **kw):
    base = texture()
    occ = None
    for k in range(frames):
        m = np.float32([[1, 0, -100 - dx * k], [0, 1, -100 - dy * k]])
        frame = cv2.warpAffine(base, m, (W, H), flags=cv2.INTER_LINEAR)
        occ = c.process(frame, k * 33_333_333, **kw)
    return occ


@pytest.mark.parametrize("mode", ["paper", "foam"])
def test_a_known_shift_gives_lk_flow_within_a_tenth_of_a_pixel(mode):
    # GIVEN a textured image translated by (2.0, 1.0) px per frame
    c = core(f"camera.mode={mode}", "camera.horizon_band=false")
    run_shift(c, 2.0, 1.0)
    f = c.last_features
    # THEN each feature's per-frame flow is |(2, 1)| within 0.1 px
    assert len(f.flow_px) > 50
    assert np.median(np.abs(f.flow_px - math.hypot(2.0, 1.0))) < 0.1


@pytest.mark.parametrize("mode", ["paper", "foam"])
def test_uniform_flow_gives_uniform_occupancy(mode):
    c = core(f"camera.mode={mode}", "camera.horizon_band=false")
    occ = run_shift(c, 3.0, 0.0)
    p = np.array(occ.occupancy)
    # eq. 1 with equal flow everywhere: each sector's share is its share of the features
    counts = np.array(occ.feature_count)
    assert p.sum() == pytest.approx(1.0, abs=1e-6)
    assert np.allclose(p, counts / counts.sum(), atol=0.02)
    assert p.max() - p.min() < 0.1


def test_faster_flow_in_one_sector_raises_its_occupancy():
    # GIVEN the left third moving 4x faster than the rest (a near obstacle on the left)
    c = core("camera.mode=foam", "camera.horizon_band=false")
    base = texture(1)
    for k in range(6):
        frame = cv2.warpAffine(base, np.float32([[1, 0, -100 - 1.0 * k], [0, 1, -100]]),
                               (W, H))
        near = cv2.warpAffine(base, np.float32([[1, 0, -100 - 4.0 * k], [0, 1, -100]]), (W, H))
        frame[:, : W // 3] = near[:, : W // 3]
        occ = c.process(frame, k * 33_333_333)
    p = np.array(occ.occupancy)
    assert p[:3].mean() > 2.5 * p[4:].mean()


def test_a_blank_image_gives_no_features_and_unknown_sectors():
    c = core("camera.mode=foam")
    for k in range(4):  # textureless, but not the same frame twice (that is a frozen camera)
        occ = c.process(np.full((H, W), 128 + k, np.uint8), k * 33_333_333)
    assert sum(occ.feature_count) == 0
    assert sum(occ.occupancy) == 0.0
    assert all(occ.unknown)


def test_paper_mode_never_reports_unknown():
    c = core("camera.mode=paper")
    blank = np.full((H, W), 128, np.uint8)
    occ = c.process(blank, 0)
    assert not any(occ.unknown)


def test_derotation_removes_the_flow_of_a_pure_yaw():
    # GIVEN the image motion of a pure yaw rate (built from the pinhole model)
    c = core("camera.mode=foam", "camera.horizon_band=false")
    yaw_rate, dt = 0.5, 1 / 30
    f = focal_px(W, math.radians(90))
    base = texture(2)
    shift = f * yaw_rate * dt  # centre-of-image shift per frame
    occ = None
    for k in range(6):
        frame = cv2.warpAffine(base, np.float32([[1, 0, -100 + shift * k], [0, 1, -100]]),
                               (W, H))
        occ = c.process(frame, int(k * dt * 1e9), yaw_rate_rad_s=yaw_rate)
    # THEN near the image centre (where the model is a translation) the flow is ~0
    pts, flow = c.last_features.points_px, c.last_features.flow_px
    centre = np.abs(pts[:, 0] - W / 2) < 60
    assert centre.sum() > 5
    assert np.median(flow[centre]) < 0.25 * shift
    # and without derotation it is the full shift
    c2 = core("camera.mode=foam", "camera.horizon_band=false", "camera.derotate=false")
    for k in range(6):
        frame = cv2.warpAffine(base, np.float32([[1, 0, -100 + shift * k], [0, 1, -100]]),
                               (W, H))
        c2.process(frame, int(k * dt * 1e9), yaw_rate_rad_s=yaw_rate)
    pts2, flow2 = c2.last_features.points_px, c2.last_features.flow_px
    assert np.median(flow2[np.abs(pts2[:, 0] - W / 2) < 60]) == pytest.approx(shift, rel=0.1)
    assert occ is not None


def test_the_horizon_band_drops_the_ground_and_follows_pitch():
    c = core("camera.mode=foam")
    pts = np.array([[320.0, 240.0], [320.0, 470.0], [320.0, 10.0]], np.float32)
    level = c.in_band(pts, (H, W), math.radians(90), 0.0, 0.0)
    assert level.tolist() == [True, False, True]  # horizon yes, near ground no, sky 40 deg ok
    # pitched 20 deg nose down, the horizon moves up: the centre row is now the ground
    pitched = c.in_band(pts, (H, W), math.radians(90), 0.0, math.radians(20))
    assert pitched.tolist()[0] is False


def test_rejects_colour_frames():
    with pytest.raises(ValueError, match="grayscale"):
        core().process(np.zeros((H, W, 3), np.uint8), 0)


def test_paper_mode_tracks_through_the_past_three_frames_with_three_lk_calls():
    # GIVEN paper mode (Algorithm 1: f_{k-1}, f_{k-2}, f_{k-3}) and an LK counter
    c = core("camera.mode=paper", "camera.horizon_band=false")
    calls = []
    lk = c._lk

    def counting(a, b, pts):
        calls.append((id(a), id(b)))
        return lk(a, b, pts)

    c._lk = counting
    base = texture()
    frames = [cv2.warpAffine(base, np.float32([[1, 0, -100 - 2 * k], [0, 1, -100]]), (W, H))
              for k in range(6)]
    per_frame = []
    for k, frame in enumerate(frames):
        calls.clear()
        c.process(frame, k * 33_333_333)
        per_frame.append(len(calls))
    # THEN frame k is tracked back through min(k, 3) frames, one LK call per step
    assert per_frame == [0, 1, 2, 3, 3, 3]
    assert len(c._frames) == 3
    # AND the flow is the mean over exactly three steps (2 px per frame)
    assert np.median(c.last_features.flow_px) == pytest.approx(2.0, abs=0.1)


@pytest.mark.parametrize("mode, lk_calls", [("paper", 1), ("foam", 2)])
def test_foam_mode_refines_each_track_at_full_resolution_and_paper_mode_does_not(
        monkeypatch, mode, lk_calls):
    # GIVEN a texture shifted by a known sub-pixel step and a count of OpenCV's LK calls
    c = core(f"camera.mode={mode}")
    calls = []
    lk = cv2.calcOpticalFlowPyrLK

    def counting(*args, **kw):
        calls.append(kw.get("maxLevel"))
        return lk(*args, **kw)

    monkeypatch.setattr(cv2, "calcOpticalFlowPyrLK", counting)
    base = texture()
    a = cv2.warpAffine(base, np.float32([[1, 0, -100], [0, 1, -100]]), (W, H))
    b = cv2.warpAffine(base, np.float32([[1, 0, -102.3], [0, 1, -98.4]]), (W, H))
    pts = np.array([[x, y] for x in range(100, 560, 40) for y in range(100, 400, 40)],
                   np.float32)
    # WHEN one step is tracked
    nxt, ok = c._lk(a, b, pts)
    # THEN paper mode calls the pyramid once (eq. 1 as the paper has it); foam mode adds a
    # full-resolution pass (level 0) started where the pyramid landed
    assert len(calls) == lk_calls
    assert calls[-1] == (0 if mode == "foam" else 3)
    # AND either way the shift is found to a twentieth of a pixel
    shift = np.median(nxt[ok] - pts[ok], axis=0)
    assert shift == pytest.approx([-2.3, 1.6], abs=0.05)


def test_features_are_binned_by_bearing_like_the_lidar():
    # GIVEN features at columns that are 10 deg sectors' edges +- a pixel
    from foam_common.sectors import column_of_bearing
    fov = math.radians(90)
    u5 = float(column_of_bearing(math.radians(5), W, fov))  # left edge of the centre sector
    assert sector_of_column(np.array([u5 - 1, u5 + 1]), W, 9, fov).tolist() == [3, 4]
    # (equal columns would have put the centre sector's edge at 284.4 px: 6.3 deg, not 5)
    assert u5 - 4 * W / 9 > 5
    assert focal_px(W, fov) == pytest.approx(320.0)


def test_a_steady_fast_pan_is_tracked_from_the_prediction_and_a_jump_from_the_full_pyramid(
        monkeypatch):
    # GIVEN camera.lk_predict and a texture panning 12 px per frame, then once 8 px back:
    # 20 px off what the last frame's motion predicts
    c = core("camera.mode=foam", "camera.lk_predict=true", "camera.horizon_band=false")
    levels: list[int] = []
    lk = cv2.calcOpticalFlowPyrLK

    def counting(*args, **kw):
        levels.append(kw.get("maxLevel"))
        return lk(*args, **kw)

    monkeypatch.setattr(cv2, "calcOpticalFlowPyrLK", counting)
    base = texture(w=W + 400)
    offsets = [12.0 * k for k in range(8)] + [12.0 * 7 - 8.0]
    per_frame = []
    for k, dx in enumerate(offsets):
        levels.clear()
        c.process(cv2.warpAffine(base, np.float32([[1, 0, -100 - dx], [0, 1, -100]]), (W, H)),
                  k * 33_333_333)
        per_frame.append(list(levels))
        if k == 6:
            steady = np.median(c.last_features.flow_px)
        if k == 7:
            before = len(c._tracks)
    # THEN a frame with only live tracks searches one pyramid level from the prediction,
    # then refines at full resolution: no full-pyramid search
    assert per_frame[6] == [1, 0]
    assert steady == pytest.approx(12.0, abs=0.1)
    # AND the jump falls back to the full pyramid (3 levels) and keeps the tracks
    assert 3 in per_frame[8]
    tracked = c._age > 0  # (the frame also detects new corners)
    flow = c._tracks[tracked, -1, 0] - c._tracks[tracked, -2, 0]
    assert tracked.sum() >= 0.9 * before
    assert np.median(flow) == pytest.approx(8.0, abs=0.1)



def test_new_corners_are_detected_after_the_occupancy_and_change_none():
    # GIVEN two cores over the same panning frames, one told to replenish after each
    # frame (the service, after publishing), one left to do it at the next frame
    eager, lazy = core("camera.mode=foam"), core("camera.mode=foam")
    base = texture()
    grew = 0
    for k in range(10):
        frame = cv2.warpAffine(base, np.float32([[1, 0, -100 - 3.0 * k], [0, 1, -100]]), (W, H))
        a, b = eager.process(frame, k * 33_333_333), lazy.process(frame, k * 33_333_333)
        # THEN both give the same occupancy, to the bit
        assert a == b
        before = len(eager._tracks)
        eager.replenish()
        grew += len(eager._tracks) > before
    # AND the detection did run outside the frame's own processing (every 4th frame)
    assert grew >= 2
