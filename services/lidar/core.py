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

Ground filter (``filter_ground``): the lidar is body-mounted, so when the vehicle
pitches or rolls its beams slope and can hit the ground. Given roll, pitch and height
above ground, a return whose point lies within ``ground_margin_m`` of the ground is
dropped from eq. 2 and from the obstacles, but it still limits what the sector can
have seen: the sector's free distance is at most the horizontal distance of its
nearest ground hit (pitched 30 deg nose-down at 2 m, the lidar sees 3.5 m ahead).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from foam_common.config import LidarConfig, resolve_switch
from foam_common.messages import LidarScan, SectorOccupancy, VehicleState
from foam_common.sectors import polar_bin, sector_of_bearing, wrap_angle

FREE_RANGE_M = 30.0  # beyond this a corridor counts as free (+inf): 3x d_max
EXTRAPOLATE_MAX_S = 0.1  # the attitude is run ahead to the scan's stamp at most this far
POLAR_BINS = 360  # the 360 deg profile for planners: 1 deg bins (a 0.3 m trunk at 17 m)


class LidarCore:
    def __init__(self, cfg: LidarConfig) -> None:
        self.cfg = cfg
        self.m = cfg.sectors
        self.hfov = math.radians(cfg.hfov_deg)
        # an extension: eq. 2 as written counts every return, the ground's too
        self.filter_ground = resolve_switch(cfg.filter_ground, cfg.mode)
        self._geometry_key: tuple | None = None
        self._seq = 0
        # free distance holds for *any* heading inside a sector: rays along every sector's
        # edges and centre (2M + 1, neighbours share an edge). Corridors of neighbouring
        # rays overlap out to 2 * half-width / sin(half a sector) (16 m for 9 sectors of a
        # 90 deg FOV at 0.7 m), beyond which braking never limits the speed anyway.
        rays = self.hfov / 2 - np.arange(2 * self.m + 1) * (self.hfov / (2 * self.m))
        self._dir = np.stack([np.cos(rays), np.sin(rays)], axis=1)  # (2M + 1, 2)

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

    def valid_returns(self, scan: LidarScan, roll_rad: float, pitch_rad: float,
                      height_m: float | None) -> tuple[np.ndarray, np.ndarray]:
        """(obstacle, ground): beams that hit something, split by whether it is the ground."""
        r = scan.ranges_m
        with np.errstate(invalid="ignore"):
            valid = np.isfinite(r) & (r >= max(self.cfg.range_min_m, 1e-6)) & \
                (r <= scan.range_max_m)
        ground = np.zeros_like(valid)
        if self.filter_ground and height_m is not None:
            cos_a, sin_a, _ = self._geometry(scan)
            # height of each beam's direction in the gravity-aligned frame (per metre)
            z_per_m = -math.sin(pitch_rad) * cos_a + \
                math.cos(pitch_rad) * math.sin(roll_rad) * sin_a
            above_ground = height_m + self.cfg.mount_height_m + np.where(valid, r, 0) * z_per_m
            ground = valid & (above_ground <= self.cfg.ground_margin_m)
            valid &= ~ground
        return valid, ground

    def process(self, scan: LidarScan, *, roll_rad: float = 0.0, pitch_rad: float = 0.0,
                height_m: float | None = None) -> SectorOccupancy:
        cfg, m = self.cfg, self.m
        cos_a, sin_a, sector = self._geometry(scan)
        r = scan.ranges_m.astype(np.float64)
        valid, ground = self.valid_returns(scan, roll_rad, pitch_rad, height_m)
        in_fov = sector >= 0

        # eq. 2 over the field of view
        use = valid & in_fov
        weight = np.where(use, cfg.d_max_m - np.minimum(np.where(use, r, cfg.d_max_m),
                                                        cfg.d_max_m), 0.0)
        per_sector = np.bincount(sector[in_fov], weights=weight[in_fov], minlength=m)[:m]
        occ = np.clip(per_sector / (cfg.epsilon + weight.sum()), 0.0, 1.0)

        # nearest return per sector (raw, uncapped)
        nearest = np.full(m, np.inf)
        if use.any():
            np.minimum.at(nearest, sector[use], r[use])
        beams = np.bincount(sector[in_fov], minlength=m)[:m]

        # only returns that a forward corridor can meet: ahead of the tail, within range
        near = valid & (r < FREE_RANGE_M)
        px, py = r[near] * cos_a[near], r[near] * sin_a[near]
        ahead = px > -cfg.corridor_half_width_m
        free = self._free_distance(px[ahead], py[ahead])
        # a beam that met the ground saw nothing beyond it: a tilted lidar (nose down while
        # accelerating) is blind ahead, and "no obstacle seen" must not read as "free"
        seen = ground & in_fov
        if seen.any():
            horizontal = r[seen] * math.cos(pitch_rad)
            visible = np.full(m, np.inf)
            np.minimum.at(visible, sector[seen], horizontal)
            free = np.minimum(free, visible)
        # the whole scan, binned all round and uncapped, for planners that look further
        polar = np.full(POLAR_BINS, np.inf, np.float32)
        np.minimum.at(polar, self._polar_bin[valid], r[valid].astype(np.float32))
        polar_seen = np.full(POLAR_BINS, np.inf, np.float32)
        if ground.any():
            np.minimum.at(polar_seen, self._polar_bin[ground],
                          (r[ground] * math.cos(pitch_rad)).astype(np.float32))
        self._seq += 1
        return SectorOccupancy(
            stamp_ns=scan.stamp_ns, seq=self._seq, source="lidar", hfov_rad=self.hfov,
            occupancy=tuple(float(x) for x in occ),
            unknown=tuple(bool(b == 0) for b in beams),
            feature_count=(0,) * m,
            nearest_range_m=tuple(float(x) for x in nearest),
            free_distance_m=tuple(float(x) for x in free),
            polar_range_m=polar, polar_seen_m=polar_seen)

    def _free_distance(self, px: np.ndarray, py: np.ndarray) -> np.ndarray:
        """Distance a disc of the corridor's half-width travels along each sector centre."""
        hw = self.cfg.corridor_half_width_m
        if px.size == 0:
            return np.full(self.m, np.inf)
        along = self._dir[:, :1] * px + self._dir[:, 1:] * py  # (M, N)
        lateral = np.abs(self._dir[:, :1] * py - self._dir[:, 1:] * px)
        # a return the disc moves away from (along <= 0) never stops it, even one already
        # inside the disc: otherwise a tree within the half-width blocks every heading
        hits = (lateral < hw) & (along > 0)
        contact = along - np.sqrt(np.maximum(hw * hw - lateral * lateral, 0.0))
        per_ray = np.where(hits, contact, np.inf).min(axis=1)
        per_sector = np.minimum(np.minimum(per_ray[0:-1:2], per_ray[1::2]), per_ray[2::2])
        return np.maximum(per_sector, 0.0)


def attitude_at(states: Sequence[VehicleState], stamp_ns: int) -> tuple[float, float, float]:
    """(roll, pitch, height) at ``stamp_ns``, extrapolated from the two newest states.

    The newest state a driver holds is older than its scan, and a multirotor pitches at
    100+ deg/s when it accelerates: 3 deg of pitch error at 6 m puts a ground hit 0.3 m
    above the ground, which is an obstacle for the ground filter (phantom trunks ahead
    at every hard start, seen in the sim). The extrapolation is limited to
    ``EXTRAPOLATE_MAX_S`` so a stale state is not run far ahead.
    """
    new = states[-1]
    att = np.array([new.roll_rad, new.pitch_rad, new.position_enu_m[2]])
    if len(states) >= 2 and states[-2].stamp_ns < new.stamp_ns:
        old = states[-2]
        dt = (new.stamp_ns - old.stamp_ns) / 1e9
        ahead = min(max((stamp_ns - new.stamp_ns) / 1e9, 0.0), EXTRAPOLATE_MAX_S)
        rate = (att - np.array([old.roll_rad, old.pitch_rad, old.position_enu_m[2]])) / dt
        att = att + rate * ahead
    return float(att[0]), float(att[1]), float(att[2])


def perceive_scan(core: LidarCore, scan: LidarScan,
                  states: Sequence[VehicleState] | VehicleState | None) -> SectorOccupancy:
    """The lidar node's work on one scan, given the newest states (oldest first; or one
    state, or none): the attitude is taken at the scan's stamp."""
    if isinstance(states, VehicleState):
        states = (states,)
    if not states:
        return core.process(scan)
    roll, pitch, height = attitude_at(states, scan.stamp_ns)
    return core.process(scan, roll_rad=roll, pitch_rad=pitch, height_m=height)
