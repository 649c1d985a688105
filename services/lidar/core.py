"""Lidar perception: a planar scan in, per-sector occupancy (paper eq. 2) out.

Paper mode: keep the beams inside the camera's field of view, cap ranges at ``d_max``
and, per sector ``s_i``,

    P_i^L = sum_{j in s_i} (d_max - d_j) / (epsilon + sum_j (d_max - d_j))       (eq. 2)

so a sector with nothing nearer than ``d_max`` scores 0. A range of 0, NaN, +inf,
below ``range_min_m`` or above the scan's ``range_max_m`` is *no return*: it adds
nothing (it is never an obstacle at 0 m).

How scan angles map to sectors is said once, in ``foam_common.sectors``: scan angles
are body-frame bearings, counter-clockwise from the nose (left positive), and sector 0
is the leftmost. The RPLIDAR's clockwise angles are converted by its driver.

Beyond eq. 2 the core also reports, per sector, the nearest return and the
``free_distance_m``: how far a disc of radius ``corridor_half_width_m`` can travel
along *any* heading inside the sector (the minimum over rays across its span) before it
touches any return of the whole 360 deg scan. The planner's clearance margin and
speed scaling use it. And the whole scan, uncapped: the nearest return per degree all
round (``polar_range_m``) and how far each degree could see (``polar_seen_m``), for a
planner that looks further than the sectors.

De-skew: a rotating lidar measures each beam at its own time within a turn (an RPLIDAR
S1 turns in 100 ms: at 10 m/s the scan smears over a metre, at 90 deg/s yaw over 9 deg).
A scan that says when its beams were measured (``LidarScan.time_increment_s``) has each
return moved, with the pose at its own time (from the states, interpolated), into the
vehicle's frame at the turn's last sample, which stamps the occupancy. A scan without that
timing, or with timing no lidar could have (a turn longer than ``MAX_TURN_S``), is taken
as instantaneous and counted (``untimed_scans``, ``mistimed_scans``).

Ground filter (``filter_ground``): the lidar is body-mounted, so when the vehicle
pitches or rolls its beams slope and can hit the ground. Given roll, pitch and height
above ground, a return whose point lies within ``ground_margin_m`` of the ground is
dropped from eq. 2 and from the obstacles, but it still limits what the sector can
have seen: the sector's free distance is at most the horizontal distance of its
nearest ground hit (pitched 30 deg nose-down at 2 m, the lidar sees 3.5 m ahead). A beam
tilted up, the other way round, passes over what stands lower than ``obstacle_top_m``: its
free view is cut where it climbs past that height (pitched 30 deg, the beams behind see
free space 3.5 m back, not to their 40 m range); one tilted down sees no further than
where it meets the ground, returned or not (a surface met at grazing incidence may send
nothing back). Returns are placed at their horizontal distance.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from foam_common.config import LidarConfig, SectorsConfig, resolve_switch
from foam_common.frames import motion_integral, pose_at, poses_at
from foam_common.messages import LidarScan, SectorOccupancy, VehicleState
from foam_common.sectors import (
    POLAR_BINS,
    corridor_free_distance,
    corridor_rays,
    polar_bin,
    sector_of_bearing,
    wrap_angle,
)

FREE_RANGE_M = 30.0  # beyond this a corridor counts as free (+inf): 3x d_max
# a sector (or the whole scan) whose beams mostly measured nothing (0 or NaN: below
# range_min, the driver's "no measurement"; or exactly range_max: saturated) is blind, not
# free; a few dropped beams are not
BLIND_SHARE = 0.5
MAX_TURN_S = 0.5  # a turn measured over longer than this is mistimed (lidars turn at 5+ Hz)
SLOPE_UP = 0.02  # a beam rising more than this per metre (1.1 deg) climbs out of the layer


@dataclass(frozen=True)
class BeamMotion:
    """Per beam (N,): the vehicle's pose when the beam was measured, relative to its pose
    at the reference instant: displacement (m) and yaw change (rad) in the reference's
    horizontal frame, and its attitude and height then (for the ground filter)."""

    dx_m: np.ndarray
    dy_m: np.ndarray
    dyaw_rad: np.ndarray
    roll_rad: np.ndarray
    pitch_rad: np.ndarray
    height_m: np.ndarray


class LidarCore:
    def __init__(self, cfg: LidarConfig, geometry: SectorsConfig) -> None:
        self.cfg = cfg
        self.m, self.hfov = geometry.count, geometry.hfov_rad
        # an extension: eq. 2 as written counts every return, the ground's too
        self.filter_ground = resolve_switch(cfg.filter_ground, cfg.mode)
        self._geometry_key: tuple | None = None
        self._seq = 0
        self.untimed_scans = 0  # flown as instantaneous: no timing from the driver
        self.mistimed_scans = 0  # ... or timing no lidar could have
        self._dir = corridor_rays(self.m, self.hfov)

    def _geometry(self, scan: LidarScan) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per-beam cos, sin and sector index, cached while the scan layout is unchanged."""
        key = (scan.angle_min_rad, scan.angle_increment_rad, scan.ranges_m.size)
        if key != self._geometry_key:
            ang = scan.angle_min_rad + scan.angle_increment_rad * np.arange(scan.ranges_m.size)
            ang = wrap_angle(ang)  # type: ignore[arg-type]
            self._cos, self._sin = np.cos(ang), np.sin(ang)
            self._sector = sector_of_bearing(ang, self.m, self.hfov)
            self._polar_bin = polar_bin(ang, POLAR_BINS)
            self._geometry_key = key
        return self._cos, self._sin, self._sector

    def _levelled(self, scan: LidarScan, motion: BeamMotion | None, roll_rad: float,
                  pitch_rad: float) -> tuple[np.ndarray, np.ndarray, np.ndarray | float]:
        """Per beam, its unit direction in the gravity-levelled frame of the nose: the
        horizontal components (x forward, y left) and the rise per metre along it (the
        body-frame directions and 0 when level)."""
        roll, pitch = (roll_rad, pitch_rad) if motion is None else \
            (motion.roll_rad, motion.pitch_rad)
        cos_a, sin_a, _ = self._geometry(scan)
        level = not (roll or pitch) if motion is None else not (np.any(roll) or np.any(pitch))
        if level:
            return cos_a, sin_a, 0.0
        sr, cr, sp, cp = np.sin(roll), np.cos(roll), np.sin(pitch), np.cos(pitch)
        return cos_a * cp + sin_a * sr * sp, sin_a * cr, -cos_a * sp + sin_a * sr * cp

    def valid_returns(self, scan: LidarScan, roll_rad: float | np.ndarray,
                      pitch_rad: float | np.ndarray, height_m: float | np.ndarray | None
                      ) -> tuple[np.ndarray, np.ndarray]:
        """(obstacle, ground): beams that hit something, split by whether it is the ground
        (the attitude and height: the scan's, or each beam's own)."""
        r = scan.ranges_m
        with np.errstate(invalid="ignore"):
            # (a range_max_m is finite: NaN and +-inf fail one of the two already)
            valid = (r >= max(self.cfg.range_min_m, 1e-6)) & (r <= scan.range_max_m)
        if not (self.filter_ground and height_m is not None):
            return valid, np.zeros_like(valid)
        cos_a, sin_a, _ = self._geometry(scan)
        # height of each beam's direction in the gravity-aligned frame (per metre)
        if np.ndim(pitch_rad):  # each beam's own attitude
            z_per_m = -np.sin(pitch_rad) * cos_a + \
                np.cos(pitch_rad) * np.sin(roll_rad) * sin_a
        else:
            z_per_m = -math.sin(pitch_rad) * cos_a + \
                math.cos(pitch_rad) * math.sin(roll_rad) * sin_a
        above_ground = height_m + self.cfg.mount_height_m + np.where(valid, r, 0) * z_per_m
        ground = valid & (above_ground <= self.cfg.ground_margin_m)
        valid &= ~ground
        return valid, ground

    def process(self, scan: LidarScan, *, roll_rad: float = 0.0, pitch_rad: float = 0.0,
                height_m: float | None = None, motion: BeamMotion | None = None,
                stamp_ns: int | None = None) -> SectorOccupancy:
        """The occupancy of one scan, stamped ``stamp_ns`` (the scan's own by default).
        With ``motion`` each beam is moved into the vehicle's frame at the reference
        instant, and judged with its own attitude and height."""
        cfg, m = self.cfg, self.m
        cos_a, sin_a, sector = self._geometry(scan)  # eq. 2's sectors: the scan's angles
        polar_index = self._polar_bin
        raw = r = scan.ranges_m.astype(np.float64)  # eq. 2 weighs the ranges as measured
        # a tilted beam's return lies below or above the scan plane's level, and off its
        # bearing: the polar profile places it where it is, levelled (pitched 20 deg, a
        # trunk 10 m ahead is 10.6 m down the beam; pitched 29 deg, the beam labelled
        # -156 deg looks along -153 deg)
        hx, hy, slope = self._levelled(scan, motion, roll_rad, pitch_rad)
        horizontal = np.hypot(hx, hy)
        flat = r * horizontal
        cos_h, sin_h = hx / horizontal, hy / horizontal
        if hx is not cos_a and motion is None:  # (a de-skewed scan is binned below)
            polar_index = polar_bin(np.arctan2(sin_h, cos_h), POLAR_BINS)
        # ... one tilted up sees free space at the flight height only until it has climbed
        # past what stands there (beyond, it passes over the trunks), one tilted down only
        # until it meets the ground, whether or not the ground sent a return (at grazing
        # incidence it may not: "no return" there is no view beyond)
        height = height_m if motion is None else motion.height_m
        over = np.full(r.size, np.inf)
        # (np.count_nonzero for any(): its overhead per call is more than a turn's test)
        if height is not None and np.count_nonzero(np.abs(slope) > SLOPE_UP):
            above = height + self.cfg.mount_height_m
            rise = np.maximum(self.cfg.obstacle_top_m - above, 0.0)
            along = np.full(r.size, np.inf)  # how far along the beam it leaves the layer
            np.divide(rise, slope, out=along, where=slope > SLOPE_UP)  # (slope: per beam)
            np.divide(above, -slope, out=along, where=slope < -SLOPE_UP)
            over = along * horizontal
        if motion is None:
            valid, ground = self.valid_returns(scan, roll_rad, pitch_rad, height_m)
        else:
            valid, ground = self.valid_returns(scan, motion.roll_rad, motion.pitch_rad,
                                               motion.height_m)
            flat, cos_h, sin_h = deskew(flat, cos_h, sin_h, motion)
            polar_index = polar_bin(np.arctan2(sin_h, cos_h), POLAR_BINS)
        in_fov = sector >= 0

        # eq. 2 over the field of view
        use = valid & in_fov
        weight = cfg.d_max_m - np.minimum(np.where(use, r, cfg.d_max_m), cfg.d_max_m)
        per_sector = np.bincount(sector[in_fov], weights=weight[in_fov], minlength=m)[:m]
        occ = np.minimum(np.maximum(per_sector / (cfg.epsilon + weight.sum()), 0.0), 1.0)

        # nearest return per sector (horizontally, uncapped)
        nearest = np.full(m, np.inf)
        if np.count_nonzero(use):
            np.minimum.at(nearest, sector[use], flat[use])
        beams = np.bincount(sector[in_fov], minlength=m)[:m]

        # only returns that a forward corridor can meet: ahead of the tail, within range
        near = valid & (flat < FREE_RANGE_M)
        flat_near = flat[near]
        px, py = flat_near * cos_a[near], flat_near * sin_a[near]
        ahead = px > -cfg.corridor_half_width_m
        free = corridor_free_distance(self._dir, px[ahead], py[ahead],
                                      cfg.corridor_half_width_m)
        with np.errstate(invalid="ignore"):
            # NaN, below range_min (0: no measurement) or at range_max and beyond (a
            # saturated receiver; "nothing there" is +inf)
            invalid = ~(np.isinf(raw) | ((raw >= max(cfg.range_min_m, 1e-6)) &
                                         (raw < scan.range_max_m)))
        blind_scan = bool(np.count_nonzero(invalid) > BLIND_SHARE * invalid.size) \
            if invalid.size else True
        blind = (np.bincount(sector[in_fov & invalid], minlength=m)[:m] > BLIND_SHARE * beams) \
            | (beams == 0) | blind_scan
        free = np.where(blind, 0.0, free)
        # a beam that met the ground saw nothing beyond it: a tilted lidar (nose down while
        # accelerating) is blind ahead, and "no obstacle seen" must not read as "free"
        seen = ground & in_fov
        if np.count_nonzero(seen):
            horizontal = flat[seen]
            visible = np.full(m, np.inf)
            np.minimum.at(visible, sector[seen], horizontal)
            free = np.minimum(free, visible)
        # the whole scan, binned all round and uncapped, for planners that look further
        polar = np.full(POLAR_BINS, np.inf, np.float32)
        np.minimum.at(polar, polar_index[valid], flat[valid].astype(np.float32))
        polar_seen = np.full(POLAR_BINS, np.inf, np.float32)
        if np.count_nonzero(ground):
            np.minimum.at(polar_seen, polar_index[ground], flat[ground].astype(np.float32))
        climbs = np.isfinite(over)
        if np.count_nonzero(climbs):
            np.minimum.at(polar_seen, polar_index[climbs], over[climbs].astype(np.float32))
        # a bin no beam fell in saw nothing: a turn de-skewed while the vehicle yaws leaves
        # a gap at the seam (at 120 deg/s, 12 deg), which would read as free to the horizon
        polar_seen[np.bincount(polar_index, minlength=POLAR_BINS)[:POLAR_BINS] == 0] = 0.0
        if blind_scan:  # a lidar that measures nothing sees nothing all round
            polar_seen[:] = 0.0
        self._seq += 1
        return SectorOccupancy(
            stamp_ns=scan.stamp_ns if stamp_ns is None else stamp_ns, seq=self._seq,
            source="lidar", hfov_rad=self.hfov,
            occupancy=tuple(occ.tolist()), unknown=tuple(blind.tolist()),
            feature_count=(0,) * m, nearest_range_m=tuple(nearest.tolist()),
            free_distance_m=tuple(free.tolist()),
            polar_range_m=polar, polar_seen_m=polar_seen)


def deskew(r: np.ndarray, cos_a: np.ndarray, sin_a: np.ndarray, motion: BeamMotion
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each beam's return, measured from where the vehicle was then, seen from where it
    is at the reference instant: (range, cos, sin of the bearing) in that frame. A beam
    without a return keeps its direction, turned with the vehicle."""
    c, s = np.cos(motion.dyaw_rad), np.sin(motion.dyaw_rad)
    ca, sa = cos_a * c - sin_a * s, sin_a * c + cos_a * s  # the beam's bearing, turned
    hit = np.isfinite(r)
    rr = np.where(hit, r, 0.0)
    x = np.where(hit, motion.dx_m + rr * ca, ca)
    y = np.where(hit, motion.dy_m + rr * sa, sa)
    n = np.hypot(x, y)
    n_safe = np.where(n > 0, n, 1.0)
    return np.where(hit, n, r), np.where(n > 0, x / n_safe, ca), np.where(n > 0, y / n_safe, sa)


def beam_motion(scan: LidarScan, states: Sequence[VehicleState]) -> tuple[BeamMotion, int]:
    """Each beam's pose relative to the pose at the turn's last sample, and that sample's
    time (the reference instant). The motion is the states' velocities and yaw rates
    integrated: a step of the position estimate during the turn moves no beam."""
    times = scan.beam_times_ns()
    ref_ns = int(times.max())
    every = np.append(times, ref_ns)
    poses = poses_at(states, every)
    moved, turned = motion_integral(states, every)
    d = moved[:-1, :2] - moved[-1, :2]
    yaw_ref = float(poses.yaw_rad[-1])
    c, s = math.cos(yaw_ref), math.sin(yaw_ref)
    return BeamMotion(dx_m=c * d[:, 0] + s * d[:, 1], dy_m=-s * d[:, 0] + c * d[:, 1],
                      dyaw_rad=turned[:-1] - turned[-1], roll_rad=poses.roll_rad[:-1],
                      pitch_rad=poses.pitch_rad[:-1],
                      height_m=poses.position_enu_m[:-1, 2]), ref_ns


def perceive_scan(core: LidarCore, scan: LidarScan,
                  states: Sequence[VehicleState] | VehicleState | None) -> SectorOccupancy:
    """The lidar node's work on one scan, given the newest states (oldest first; or one
    state, or none): an instantaneous scan is judged with the attitude at its stamp, a
    timed one de-skewed beam by beam (:func:`deskew`)."""
    if isinstance(states, VehicleState):
        states = (states,)
    dt = scan.time_increment_s
    if dt is None:
        core.untimed_scans += 1
    elif dt and abs(dt) * (scan.ranges_m.size - 1) > MAX_TURN_S:
        core.mistimed_scans += 1
    elif dt and states:
        motion, ref_ns = beam_motion(scan, states)
        return core.process(scan, motion=motion, stamp_ns=ref_ns)
    if not states:
        return core.process(scan)
    pose = pose_at(states, scan.stamp_ns)
    return core.process(scan, roll_rad=pose.roll_rad, pitch_rad=pose.pitch_rad,
                        height_m=float(pose.position_enu_m[2]))
