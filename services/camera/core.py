"""Camera perception: grayscale frame in, per-sector occupancy (paper eq. 1) out.

Paper mode, exactly: detect Shi-Tomasi corners in the current frame ``f_k`` and track
them with pyramidal Lucas-Kanade back through ``f_{k-1}``, ``f_{k-2}``, ``f_{k-3}``
("the past three frames"); a feature's flow ``v_j`` is its mean displacement per
frame over that span, and only features tracked through every step count ("reliable
optical flow values"). Then, per sector ``s_i`` (equal angles, ``foam_common.sectors``),

    P_i^C = sum_{j in s_i} v_j / (epsilon + sum_j v_j)                      (eq. 1)

Extensions (each a switch in :class:`CameraConfig`, all on in foam mode):

- ``track_features``: keep tracks alive frame to frame with one LK call and detect new
  corners only every few frames or when tracks run short, instead of detecting and
  tracking three frames back every frame (about 3x less work).
- ``derotate``: subtract the image motion a yaw rate makes (it says nothing about
  distance) using the pinhole model, given the vehicle's yaw rate.
- ``unknown_when_sparse``: a sector with fewer than ``min_features_per_sector``
  features is *unknown*, not free (a textureless pole gives no corners).
- ``horizon_band``: drop features more than ``band_below_deg`` below the horizon (the
  ground near the vehicle, which flows fast whatever lies ahead) or more than
  ``band_above_deg`` above it; the horizon row follows the vehicle's pitch and roll.
  At 2 m altitude, 12 deg below the horizon is the ground 9.4 m ahead: about
  ``d_max``, so the camera judges what the lidar judges.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from foam_common.config import CameraConfig, SectorsConfig, resolve_switch
from foam_common.frames import Pose, pose_at
from foam_common.messages import Image, SectorOccupancy, VehicleState
from foam_common.sectors import (
    POLAR_BINS,
    centre_bearings_rad,
    corridor_free_distance,
    corridor_rays,
    focal_px,
    polar_bin,
    sector_of_bearing,
    sector_of_column,
)
from services.camera.depth import (
    DepthSettings,
    FeatureDepth,
    camera_matrix_enu,
    feature_depths,
    polar_profile,
)
from services.camera.image_geometry import near_horizon, rotation_flow_px

NS_PER_S = 1e9
REPLENISH_EVERY_FRAMES = 4  # new corners every 4th frame keeps tracks dense at 30 Hz
REPLENISH_BELOW_FRACTION = 0.5  # ... or at once when fewer than half the wanted tracks live
LK_MAX_ERROR = 30.0  # LK residual above this: a lost feature
CORRIDOR_HALF_WIDTH_M = 0.7  # a sector's free distance: the lidar's default corridor
AGREE_SHARE = 0.15  # a track's successive depth estimates agree within this share


@dataclass(frozen=True)
class FeatureFlow:
    """What the core saw in one frame, for plots and tests."""

    points_px: np.ndarray  # (N, 2) current positions (u right, v down)
    flow_px: np.ndarray  # (N,) per-frame flow magnitude used in eq. 1
    sector: np.ndarray  # (N,) sector index of each feature


class CameraCore:
    """Stateful over frames; time is passed in with every frame."""

    def __init__(self, cfg: CameraConfig, geometry: SectorsConfig) -> None:
        self.cfg = cfg
        self.m, self.hfov = geometry.count, geometry.hfov_rad
        self.track = resolve_switch(cfg.track_features, cfg.mode)
        self.derotate = resolve_switch(cfg.derotate, cfg.mode)
        self.unknown_sparse = resolve_switch(cfg.unknown_when_sparse, cfg.mode)
        self.band = resolve_switch(cfg.horizon_band, cfg.mode)
        # depth needs tracks that live longer than one frame: only with track_features
        self.metric = resolve_switch(cfg.metric_depth, cfg.mode) and self.track
        # positions kept per track (newest last): eq. 1's span, or the parallax's
        self._n_hist = max(cfg.flow_frames, cfg.depth_frames if self.metric else 0) + 1
        self._rays = corridor_rays(self.m, self.hfov)
        win = (cfg.lk_window_px, cfg.lk_window_px)
        self._lk_params = dict(winSize=win, maxLevel=cfg.lk_levels,
                        criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.03))
        refine = cfg.lk_refine_px
        self._refine_params = dict(
            winSize=(refine, refine), maxLevel=0, flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
            criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.01)) \
            if resolve_switch(cfg.lk_refine, cfg.mode) else None
        levels = cfg.lk_predict_levels
        self._predict_params = dict(
            winSize=win, maxLevel=levels, flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
            criteria=self._lk_params["criteria"]) \
            if cfg.lk_predict else None
        # a predicted search that ends further than its pyramid reaches from the guess has
        # not converged from it: the full pyramid instead
        self._predict_reach_px = (cfg.lk_window_px // 2) * 2 ** levels
        self._seq = 0
        self.frozen_frames = 0
        self.reset()

    def reset(self) -> None:
        # f_{k-1} .. f_{k-flow_frames}: the current frame is tracked back through these
        self._frames: deque[tuple[np.ndarray, int]] = deque(maxlen=self.cfg.flow_frames)
        self._tracks = np.empty((0, self._n_hist, 2), np.float32)  # newest last
        self._age = np.empty(0, np.int32)
        # per track: its last triangulated world point and how many estimates in a row
        # agreed with the one before (a mismatch or a feature sliding along an edge jumps)
        self._point = np.full((0, 3), np.nan)
        self._agree = np.empty(0, np.int32)
        self._live = np.empty(0, np.int64)  # tracks used in the current frame
        self._replenish_in: np.ndarray | None = None  # the frame to detect new corners in
        # per frame, newest last: the camera's rotation to ENU and its position (NaN: the
        # frame had no pose)
        self._cam_r: deque[np.ndarray] = deque(maxlen=self._n_hist)
        self._cam_c: deque[np.ndarray] = deque(maxlen=self._n_hist)
        self.last_depth: FeatureDepth | None = None
        self._frame_index = 0
        self.last_features: FeatureFlow | None = None

    # ------------------------------------------------------------ helpers

    def _detect(self, frame: np.ndarray, mask: np.ndarray | None, n: int) -> np.ndarray:
        pts = cv2.goodFeaturesToTrack(frame, maxCorners=n, qualityLevel=self.cfg.quality_level,
                                      minDistance=self.cfg.min_distance_px, mask=mask,
                                      blockSize=self.cfg.block_size_px)
        return np.empty((0, 2), np.float32) if pts is None else pts.reshape(-1, 2)

    def _lk(self, a: np.ndarray, b: np.ndarray, pts: np.ndarray,
            guess: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Track ``pts`` from image ``a`` into ``b``; returns new points and an ok mask.
        ``guess``: where each point is expected in ``b`` (NaN: no guess), searched only
        over ``lk_predict_levels`` pyramid levels when ``lk_predict`` is on."""
        if len(pts) == 0:
            return pts, np.zeros(0, bool)
        h, w = a.shape
        p0 = np.ascontiguousarray(pts, np.float32).reshape(-1, 1, 2)
        nxt = p0.copy()
        ok = np.zeros(len(p0), bool)
        full = np.ones(len(p0), bool)  # tracked over the whole pyramid from zero motion
        if guess is not None and self._predict_params is not None:
            has = np.isfinite(guess[:, 0])
            if has.any():
                g = np.ascontiguousarray(guess[has], np.float32).reshape(-1, 1, 2)
                q, st, err = cv2.calcOpticalFlowPyrLK(a, b, p0[has], g.copy(),
                                                      **self._predict_params)
                good = (st.reshape(-1) == 1) & (err.reshape(-1) < LK_MAX_ERROR) & \
                    (np.abs(q - g).reshape(-1, 2).max(axis=1) <= self._predict_reach_px)
                nxt[has], ok[has] = q, good
                # a guess at the image's edge (half a window) is a feature leaving it: a
                # second search would lose it too
                e = self.cfg.lk_window_px // 2
                inside = (g[:, 0, 0] >= e) & (g[:, 0, 0] < w - e) & (g[:, 0, 1] >= e) & \
                    (g[:, 0, 1] < h - e)
                full[np.flatnonzero(has)[good | ~inside]] = False
        if full.any():
            q, st, err = cv2.calcOpticalFlowPyrLK(a, b, p0[full], None, **self._lk_params)
            nxt[full] = q
            ok[full] = (st.reshape(-1) == 1) & (err.reshape(-1) < LK_MAX_ERROR)
        if self._refine_params is not None:
            # the pyramid's 15 px window around a pane's dot takes in the background seen
            # through the glass and lands between the two motions; a small window started
            # there follows the dot (glass, tuning seeds 1000-1089: 58 of 90 flights
            # against 42; docs/results.md)
            fine, st_fine, _ = cv2.calcOpticalFlowPyrLK(a, b, p0, nxt.copy(),
                                                        **self._refine_params)
            nxt = np.where(st_fine.reshape(-1, 1, 1) == 1, fine, nxt)
        nxt = nxt.reshape(-1, 2)
        ok &= (nxt[:, 0] >= 0) & (nxt[:, 0] < w) & (nxt[:, 1] >= 0) & (nxt[:, 1] < h)
        return nxt, ok

    def in_band(self, pts: np.ndarray, shape: tuple[int, int], hfov_rad: float,
                roll_rad: float, pitch_rad: float) -> np.ndarray:
        """Features near the horizon (pitch positive = nose down, FLU)."""
        return near_horizon(pts, shape, hfov_rad, roll_rad, pitch_rad,
                            self.cfg.band_below_deg, self.cfg.band_above_deg)

    # ------------------------------------------------------------ flow per mode

    def _flow_paper(self, frame: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Detect in f_k, track back through f_{k-1}, f_{k-2}, f_{k-3} (one LK call each);
        (points, mean step)."""
        pts = self._detect(frame, None, self.cfg.max_corners)
        steps = len(self._frames)
        if steps == 0 or len(pts) == 0:
            return pts, np.zeros((len(pts), 2), np.float32)
        ok = np.ones(len(pts), bool)
        cur_img, cur = frame, pts
        for prev_img, _ in reversed(self._frames):
            nxt, good = self._lk(cur_img, prev_img, cur)
            ok &= good
            cur_img, cur = prev_img, nxt
        disp = (pts - cur) / steps  # mean forward displacement per frame
        return pts[ok], disp[ok]

    def _flow_tracked(self, frame: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cfg = self.cfg
        n_hist = self._n_hist
        if self._frames and len(self._tracks):
            prev_img = self._frames[-1][0]
            last = self._tracks[:, -1]
            # a tracked feature moves about as it did the frame before (30 Hz)
            guess = np.where((self._age > 0)[:, None], 2 * last - self._tracks[:, -2], np.nan)
            nxt, ok = self._lk(prev_img, frame, last, guess)
            self._tracks = np.concatenate([self._tracks[:, 1:], nxt[:, None]], axis=1)[ok]
            self._age = np.minimum(self._age[ok] + 1, n_hist - 1)
            self._point, self._agree = self._point[ok], self._agree[ok]
        if (self._frame_index % REPLENISH_EVERY_FRAMES == 0
                or len(self._tracks) < REPLENISH_BELOW_FRACTION * cfg.max_corners):
            self._replenish_in = frame
        self._live = np.flatnonzero(self._age > 0)
        pts = self._tracks[self._live, -1]
        age = np.minimum(self._age[self._live], cfg.flow_frames)  # eq. 1's span
        first = self._tracks[self._live, n_hist - 1 - age]  # position `age` frames ago
        return pts, (pts - first) / age[:, None]

    def replenish(self) -> None:
        """Detect new corners in the last frame where its tracks ran short or it was their
        turn. They have no flow before the next frame, so the frame's occupancy never
        needs them: a service calls this after publishing it, off the image -> command
        path, and ``process`` does it first if nobody did."""
        frame, self._replenish_in = self._replenish_in, None
        if frame is None:
            return
        cfg = self.cfg
        mask = None
        if len(self._tracks):
            mask = np.full(frame.shape, 255, np.uint8)
            for u, v in self._tracks[:, -1].astype(np.int32):
                cv2.circle(mask, (int(u), int(v)), int(cfg.min_distance_px), 0, -1)
        new = self._detect(frame, mask, max(0, cfg.max_corners - len(self._tracks)))
        if len(new):
            hist = np.repeat(new[:, None, :], self._n_hist, axis=1)
            self._tracks = np.concatenate([self._tracks, hist.astype(np.float32)])
            self._age = np.concatenate([self._age, np.zeros(len(new), np.int32)])
            self._point = np.concatenate([self._point, np.full((len(new), 3), np.nan)])
            self._agree = np.concatenate([self._agree, np.zeros(len(new), np.int32)])

    # ------------------------------------------------------------ entry point

    def process(self, frame: np.ndarray, stamp_ns: int, *, yaw_rate_rad_s: float = 0.0,
                roll_rad: float = 0.0, pitch_rad: float = 0.0, pose: Pose | None = None
                ) -> SectorOccupancy | None:
        """Eq. 1 for one frame. ``frame`` is (H, W) uint8 grayscale. ``pose``: where the
        camera's vehicle was at ``stamp_ns`` (the metric depth needs it). None for a
        frozen frame (identical to the previous one): the camera is then stale."""
        if frame.ndim != 2 or frame.dtype != np.uint8:
            raise ValueError(f"frame: expected (H, W) uint8 grayscale, got {frame.shape} "
                             f"{frame.dtype}")
        self.replenish()
        hfov = self.hfov
        if pose is not None and self.cfg.mount_forward_m:  # the camera's own centre
            pose = pose.ahead(self.cfg.mount_forward_m)
        if self._frames and self._frames[-1][0].shape != frame.shape:
            self.reset()  # a resolution change invalidates every track
        prev = self._frames[-1][0] if self._frames else None
        # (a sample of the pixels first: a new frame differs in it, and that is cheap)
        if prev is not None and np.array_equal(prev.reshape(-1)[::97], frame.reshape(-1)[::97]) \
                and np.array_equal(prev, frame):
            # the very same pixels again: a driver re-sending its last buffer (a real
            # sensor's noise never repeats a frame). No flow would read as "all free".
            self.frozen_frames += 1
            return None
        dt_s = (stamp_ns - self._frames[-1][1]) / NS_PER_S if self._frames else 0.0

        pts, disp = self._flow_tracked(frame) if self.track else self._flow_paper(frame)
        self._frames.append((frame, stamp_ns))
        self._cam_r.append(camera_matrix_enu(pose) if pose else np.full((3, 3), np.nan))
        self._cam_c.append(pose.position_enu_m if pose else np.full(3, np.nan))
        self._frame_index += 1
        settings = self._settings(frame.shape, hfov)
        depth = self._depth(pose, settings) if self.metric else None

        if self.derotate and len(pts) and dt_s > 0:
            disp = disp - rotation_flow_px(pts, frame.shape, hfov, yaw_rate_rad_s, dt_s)
        keep = np.ones(len(pts), bool)
        if self.band and len(pts):
            keep = self.in_band(pts, frame.shape, hfov, roll_rad, pitch_rad)
        pts, disp = pts[keep], disp[keep]
        flow = np.hypot(disp[:, 0], disp[:, 1]) if len(pts) else np.zeros(0)
        sector = sector_of_column(pts[:, 0], frame.shape[1], self.m, hfov) if len(pts) else \
            np.zeros(0, np.int64)
        self.last_features = FeatureFlow(pts, flow, sector)
        return self._occupancy(stamp_ns, hfov, flow, sector, depth, settings)

    def _settings(self, shape: tuple[int, int], hfov: float) -> DepthSettings:
        cfg = self.cfg
        h, w = shape
        return DepthSettings(
            focal_px=focal_px(w, hfov), cx_px=(w - 1) / 2, cy_px=(h - 1) / 2,
            noise_px=cfg.feature_noise_px, max_rel_error=cfg.depth_max_rel_error,
            consistency_px=cfg.consistency_px, obstacle_band_m=cfg.obstacle_band_m,
            ground_margin_m=cfg.ground_margin_m,
            seen_below_rad=math.radians(cfg.band_below_deg),
            seen_above_rad=math.radians(cfg.seen_above_deg), forward_m=cfg.mount_forward_m)

    def _depth(self, now: Pose | None, s: DepthSettings) -> FeatureDepth | None:
        """Each live track's depth from its parallax since the oldest frame it was seen in
        (at most ``depth_frames``) with a pose; None without a pose now."""
        self.last_depth = None
        if now is None:
            return None
        cfg, n_hist = self.cfg, self._n_hist
        cam_r, cam_c = np.stack(self._cam_r), np.stack(self._cam_c)
        known = np.isfinite(cam_c[:, 0])  # oldest first
        age = self._age[self._live]
        mid_age = age // 2
        last = len(cam_c) - 1
        # the oldest frame the track was seen in (at most depth_frames back) and the one
        # halfway, both with a pose
        use = (age >= 2) & (age <= last)
        use[use] &= known[last - age[use]] & known[last - mid_age[use]]
        tracks = self._tracks[self._live[use]]
        age, mid_age = age[use], mid_age[use]
        rows = np.arange(len(age))
        fd = feature_depths(
            tracks[:, -1], tracks[rows, n_hist - 1 - age], tracks[rows, n_hist - 1 - mid_age],
            now, cam_r[last - age], cam_c[last - age], cam_r[last - mid_age],
            cam_c[last - mid_age], s, old_group=age, mid_group=mid_age)
        # an obstacle only once successive estimates agree
        idx = self._live[use]
        jump = np.linalg.norm(fd.point_enu_m - self._point[idx], axis=1)  # NaN: no pair
        agree = fd.metric & (jump <= AGREE_SHARE * np.where(fd.metric, fd.range_m, 0.0))
        self._agree[idx] = np.where(agree, self._agree[idx] + 1, 0)
        self._point[idx] = fd.point_enu_m
        fd = dataclasses.replace(fd, obstacle=fd.obstacle &
                                 (self._agree[idx] >= cfg.depth_confirmations))
        self.last_depth = fd
        return fd

    def _occupancy(self, stamp_ns: int, hfov: float, flow: np.ndarray, sector: np.ndarray,
                   depth: FeatureDepth | None, settings: DepthSettings) -> SectorOccupancy:
        m = self.m
        per_sector = np.bincount(sector, weights=flow, minlength=m)[:m]
        counts = np.bincount(sector, minlength=m)[:m]
        occ = per_sector / (self.cfg.epsilon + flow.sum())
        occ = np.clip(occ, 0.0, 1.0)
        if self.unknown_sparse:
            unknown = tuple(bool(c < self.cfg.min_features_per_sector) for c in counts)
        else:
            unknown = (False,) * m
        self._seq += 1
        nearest = free = (math.inf,) * m
        polar_range = polar_seen = confidence = None
        if depth is not None:
            nearest, free, confidence, polar_range, polar_seen = self._metric_sectors(
                depth, settings, hfov)
        return SectorOccupancy(stamp_ns=stamp_ns, seq=self._seq, source="camera", hfov_rad=hfov,
                               occupancy=tuple(float(x) for x in occ), unknown=unknown,
                               feature_count=tuple(int(c) for c in counts),
                               nearest_range_m=nearest, free_distance_m=free,
                               polar_range_m=polar_range, polar_seen_m=polar_seen,
                               depth_confidence=confidence)

    def _metric_sectors(self, fd: FeatureDepth, s: DepthSettings, hfov: float) -> tuple:
        """Per sector: nearest obstacle, free distance (corridor, and no further than the
        view is known free), the share of features with a depth; the polar profile."""
        m = self.m
        polar_range, polar_seen = polar_profile(fd, s, POLAR_BINS, hfov)
        sector = sector_of_bearing(fd.bearing_rad, m, hfov)
        inside = sector >= 0
        nearest = np.full(m, np.inf)
        obs = fd.obstacle & inside
        horizontal = np.where(fd.metric, fd.range_m * np.cos(fd.elevation_rad), np.inf)
        if obs.any():
            np.minimum.at(nearest, sector[obs], horizontal[obs])
        o = fd.obstacle
        free = corridor_free_distance(self._rays, horizontal[o] * np.cos(fd.bearing_rad[o]),
                                      horizontal[o] * np.sin(fd.bearing_rad[o]),
                                      CORRIDOR_HALF_WIDTH_M)
        centres = polar_bin(centre_bearings_rad(m, hfov), POLAR_BINS)
        free = np.minimum(free, polar_seen[centres])
        counts = np.bincount(sector[inside], minlength=m)[:m]
        resolved = np.bincount(sector[inside & fd.metric], minlength=m)[:m]
        confidence = np.divide(resolved, counts, out=np.zeros(m), where=counts > 0)
        return (tuple(float(x) for x in nearest), tuple(float(x) for x in free),
                tuple(float(x) for x in confidence), polar_range, polar_seen)


def perceive_image(core: CameraCore, image: Image,
                   states: Sequence[VehicleState] | VehicleState | None
                   ) -> SectorOccupancy | None:
    """The camera node's work on one Image, given the newest states (oldest first; or one
    state, or none): eq. 1 derotates with the newest, the depth takes the pose at the
    frame's stamp."""
    if isinstance(states, VehicleState):
        states = (states,)
    kw: dict = {}
    if states:
        state = states[-1]
        kw = dict(yaw_rate_rad_s=state.yaw_rate_rad_s, roll_rad=state.roll_rad,
                  pitch_rad=state.pitch_rad, pose=pose_at(states, image.stamp_ns))
    if not math.isclose(image.hfov_rad, core.hfov, rel_tol=1e-6):
        raise ValueError(f"the image's field of view is {math.degrees(image.hfov_rad):.1f} deg, "
                         f"sectors.hfov_deg {math.degrees(core.hfov):.1f}: one field of view "
                         f"for the camera that took it and the node that perceives it")
    return core.process(image.to_array(), image.stamp_ns, **kw)
