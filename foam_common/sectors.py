"""Sector geometry shared by the camera, the lidar and the planner.

The field of view (``hfov_rad``, centred on the nose) is split into ``M`` sectors of
equal *angle* (M odd), numbered left to right as in the paper: index 0 is the leftmost,
index ``M // 2`` (the paper's median sector ``(M + 1) / 2``) looks straight ahead.

Bearings are body-frame FLU: counter-clockwise from the nose seen from above, so
*left is positive*. Sector ``i`` spans bearings
``(hfov/2 - (i+1)*w, hfov/2 - i*w]`` with ``w = hfov / M``; its centre bearing is
``hfov/2 - (i + 0.5) * w`` (M = 9 over 90 deg: 10 deg per sector, the paper's yaw step).

The camera reaches the same sectors through the pinhole model the sim's camera renders
with: an image column ``u`` (OpenCV pixel coordinates, pixel centres at integers, 0 at
the left) looks along the bearing ``beta`` with ``u = c_x - f * tan(beta)``,
``c_x = (W - 1) / 2`` and ``f = (W / 2) / tan(hfov / 2)``. Equal angles are *not* equal
columns: in a 640 px, 90 deg image the centre sector is 56 px wide, the edge ones 96 px.
So an obstacle at any bearing falls in the same sector index for the camera and the
lidar, and eq. 3 adds values of the same wedge.
"""

from __future__ import annotations

import math

import numpy as np


def median_index(m: int) -> int:
    """0-based index of the straight-ahead sector."""
    return m // 2


def centre_bearings_rad(m: int, hfov_rad: float) -> np.ndarray:
    """Centre bearing of each sector, left (positive) to right (negative)."""
    w = hfov_rad / m
    return hfov_rad / 2 - (np.arange(m) + 0.5) * w


def edge_bearings_rad(m: int, hfov_rad: float) -> np.ndarray:
    """The M + 1 sector edges, left (+hfov/2) to right (-hfov/2)."""
    return hfov_rad / 2 - np.arange(m + 1) * (hfov_rad / m)


def sector_of_bearing(bearing_rad: np.ndarray, m: int, hfov_rad: float) -> np.ndarray:
    """Sector index per bearing, -1 outside the field of view."""
    b = np.asarray(bearing_rad, dtype=np.float64)
    idx = np.floor((hfov_rad / 2 - b) / (hfov_rad / m)).astype(np.int64)
    inside = np.abs(b) <= hfov_rad / 2
    # the right edge bearing -hfov/2 belongs to the last sector (np.maximum/np.minimum:
    # np.clip's own checks cost more than the clipping, on a planner's few hundred bearings)
    idx = np.minimum(np.maximum(idx, 0), m - 1)
    return np.where(inside, idx, -1)


def focal_px(width_px: int, hfov_rad: float) -> float:
    """The pinhole focal length in pixels of an image ``width_px`` wide."""
    return (width_px / 2) / math.tan(hfov_rad / 2)


def bearing_of_column(u_px: np.ndarray, width_px: int, hfov_rad: float) -> np.ndarray:
    """The bearing (left positive) an image column looks along."""
    u = np.asarray(u_px, dtype=np.float64)
    return np.arctan(((width_px - 1) / 2 - u) / focal_px(width_px, hfov_rad))


def column_of_bearing(bearing_rad: np.ndarray, width_px: int, hfov_rad: float) -> np.ndarray:
    """The image column (float) a bearing inside the field of view projects to."""
    b = np.asarray(bearing_rad, dtype=np.float64)
    return (width_px - 1) / 2 - focal_px(width_px, hfov_rad) * np.tan(b)


def sector_of_column(u_px: np.ndarray, width_px: int, m: int, hfov_rad: float) -> np.ndarray:
    """Sector index per image column (float pixel coordinates allowed).

    Columns within half a pixel of the image's edge belong to the edge sectors."""
    b = np.clip(bearing_of_column(u_px, width_px, hfov_rad), -hfov_rad / 2, hfov_rad / 2)
    return sector_of_bearing(b, m, hfov_rad)


POLAR_BINS = 360  # the sensors' all-round profiles: 1 deg bins (a 0.3 m trunk at 17 m)


def polar_bin(bearing_rad: np.ndarray, bins: int) -> np.ndarray:
    """The bin of each bearing in a polar profile of ``bins`` all round (bin 0 starts at
    -pi): the lidar's ``polar_range_m`` and whoever reads it."""
    k = np.floor((wrap_angle(np.asarray(bearing_rad)) + math.pi) / (2 * math.pi) * bins)
    return np.minimum(np.maximum(k.astype(np.int64), 0), bins - 1)


def polar_bearings_rad(bins: int) -> np.ndarray:
    """Centre bearing of each bin of a polar profile."""
    return -math.pi + (np.arange(bins) + 0.5) * (2 * math.pi / bins)


def wrap_angle(a: float) -> float:
    """An angle in [-pi, pi)."""
    return (a + np.pi) % (2 * np.pi) - np.pi


def corridor_rays(m: int, hfov_rad: float) -> np.ndarray:
    """Unit directions (2M + 1, 2) along every sector's edges and centre (neighbours share
    an edge): a free distance holds for *any* heading inside a sector when it holds along
    these. Corridors of neighbouring rays overlap out to 2 * half-width / sin(half a
    sector) (16 m for 9 sectors of a 90 deg FOV at 0.7 m), beyond which braking never
    limits the speed anyway."""
    rays = hfov_rad / 2 - np.arange(2 * m + 1) * (hfov_rad / (2 * m))
    return np.stack([np.cos(rays), np.sin(rays)], axis=1)


def corridor_free_distance(dirs: np.ndarray, px: np.ndarray, py: np.ndarray,
                           half_width_m: float) -> np.ndarray:
    """Per sector, how far a disc of radius ``half_width_m`` travels along any of its
    :func:`corridor_rays` before it touches one of the points (body frame, metres)."""
    m = (len(dirs) - 1) // 2
    hw = half_width_m
    # Only a point within the half-width of the fan (the rays span less than 180 deg: the
    # FOV's bound) can touch a corridor: one further left of the left edge's line, or
    # right of the right edge's, than the half-width is that far from every ray. The
    # others are left out before the (2M + 1) x N work; the figures are the same.
    slack = hw + 1e-6  # a rounding's worth more: never leave out one that touches
    near = (dirs[0, 0] * py - dirs[0, 1] * px < slack) & \
        (dirs[-1, 0] * py - dirs[-1, 1] * px > -slack)
    px, py = px[near], py[near]
    if px.size == 0:
        return np.full(m, np.inf)
    along = dirs[:, :1] * px + dirs[:, 1:] * py  # (2M + 1, N)
    lateral = np.abs(dirs[:, :1] * py - dirs[:, 1:] * px)
    # a point the disc moves away from (along <= 0) never stops it, even one already
    # inside the disc: otherwise a tree within the half-width blocks every heading
    hit = np.flatnonzero((lateral < hw) & (along > 0))  # (ray, point) pairs, flattened
    lat = lateral.ravel()[hit]
    # the root only where the disc meets a point, each ray's least straight into its slot
    per_ray = np.full(len(dirs), np.inf)
    np.minimum.at(per_ray, hit // px.size,
                  along.ravel()[hit] - np.sqrt(np.maximum(hw * hw - lat * lat, 0.0)))
    per_sector = np.minimum(np.minimum(per_ray[0:-1:2], per_ray[1::2]), per_ray[2::2])
    return np.maximum(per_sector, 0.0)
