"""A remembered polar profile (the lidar's scan, the metric camera's view) in the world."""

from __future__ import annotations

import dataclasses
import itertools
from dataclasses import dataclass

import numpy as np

from foam_common.sectors import polar_bin


@dataclass(frozen=True, eq=False)
class Profile:
    """One remembered polar profile, placed in the world."""

    stamp_ns: int
    points_xy: np.ndarray  # its returns in the world (N, 2)
    origin_xy: np.ndarray  # where the vehicle was when it was taken
    yaw_rad: float  # the vehicle's yaw then: bin k lies at yaw + the bin's bearing
    seen_m: np.ndarray  # per bin, how far it saw free: to the nearest return or the ground
    source: str  # "lidar" or "camera"
    lidar_blind: np.ndarray | None = None  # camera: per point, the lidar was blind to it

    def keep(self, mask: np.ndarray) -> Profile:
        """The same profile with only the points where ``mask`` holds."""
        return dataclasses.replace(
            self, points_xy=self.points_xy[mask],
            lidar_blind=None if self.lidar_blind is None else self.lidar_blind[mask])


def seen_past_m(scan: Profile, pts: np.ndarray, spread_bins: int) -> np.ndarray:
    """Per world point, how far ``scan`` saw free space past it (negative: short of it),
    the least over its bin and ``spread_bins`` either side (a trunk's edge)."""
    rel = pts - scan.origin_xy
    rng = np.hypot(rel[:, 0], rel[:, 1])
    seen, n = scan.seen_m, len(scan.seen_m)
    b = polar_bin(np.arctan2(rel[:, 1], rel[:, 0]) - scan.yaw_rad, n)
    # bin by bin (a minimum along an axis of three or five runs row by row, slowly)
    least = seen[b]
    for k in range(1, spread_bins + 1):
        least = np.minimum(least, np.minimum(seen[(b + k) % n], seen[(b - k) % n]))
    return least - rng


def split_at(a: np.ndarray, cuts: np.ndarray) -> list[np.ndarray]:
    """``np.split(a, cuts)``: the same views, without its cost per piece (a scan's
    hundred segments)."""
    bounds = [0, *np.asarray(cuts).tolist(), len(a)]
    return [a[lo:hi] for lo, hi in itertools.pairwise(bounds)]
