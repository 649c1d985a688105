"""Sector geometry shared by the camera, the lidar and the planner.

The field of view (``hfov_rad``, centred on the nose) is split into ``M`` equal
sectors (M odd), numbered left to right as in the paper: index 0 is the leftmost,
index ``M // 2`` (the paper's median sector ``(M + 1) / 2``) looks straight ahead.

Bearings are body-frame FLU: counter-clockwise from the nose seen from above, so
*left is positive*. Sector ``i`` spans bearings
``(hfov/2 - (i+1)*w, hfov/2 - i*w]`` with ``w = hfov / M``; its centre bearing is
``hfov/2 - (i + 0.5) * w``. An image column ``u`` (0 at the left edge) maps to
sector ``floor(u / width * M)``: the same split, since columns grow to the right.
"""

from __future__ import annotations

import numpy as np


def check_sectors(m: int) -> int:
    if not isinstance(m, int) or m < 1 or m % 2 == 0 or m > 63:
        raise ValueError(f"sectors = {m!r}: must be an odd integer in [1, 63]")
    return m


def median_index(m: int) -> int:
    """0-based index of the straight-ahead sector."""
    return m // 2


def centre_bearings_rad(m: int, hfov_rad: float) -> np.ndarray:
    """Centre bearing of each sector, left (positive) to right (negative)."""
    w = hfov_rad / m
    return hfov_rad / 2 - (np.arange(m) + 0.5) * w


def sector_of_bearing(bearing_rad: np.ndarray, m: int, hfov_rad: float) -> np.ndarray:
    """Sector index per bearing, -1 outside the field of view."""
    b = np.asarray(bearing_rad, dtype=np.float64)
    idx = np.floor((hfov_rad / 2 - b) / (hfov_rad / m)).astype(np.int64)
    inside = np.abs(b) <= hfov_rad / 2
    idx = np.clip(idx, 0, m - 1)  # the right edge bearing -hfov/2 belongs to the last sector
    return np.where(inside, idx, -1)


def sector_of_column(u_px: np.ndarray, width_px: int, m: int) -> np.ndarray:
    """Sector index per image column (float pixel coordinates allowed)."""
    idx = np.floor(np.asarray(u_px, dtype=np.float64) / width_px * m).astype(np.int64)
    return np.clip(idx, 0, m - 1)


def wrap_angle(a: float) -> float:
    """An angle in [-pi, pi)."""
    return (a + np.pi) % (2 * np.pi) - np.pi
