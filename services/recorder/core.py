"""The recorder's pure part: what a FOAM message looks like in a viewer, in plain numbers.

:mod:`services.recorder.view` turns these into Foxglove schema messages; everything that
can be wrong about a picture (a sector drawn on the wrong side, a yaw turning the wrong
way, a colour scale upside down) is decided here and unit-tested without the SDK.

Frames: ``world`` is ENU, ``base_link`` FLU at the vehicle's position (the state's attitude),
``lidar`` and ``camera`` fixed on it. Sectors are numbered left to right as everywhere
(:func:`foam_common.sectors.edge_bearings_rad`).
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from foam_common.sectors import column_of_bearing, edge_bearings_rad

# base_link -> camera_optical: the camera looks along the nose, x right, y down (ROS's
# optical-frame convention, the one Foxglove's image panel projects with)
CAMERA_OPTICAL_QUATERNION = (-0.5, 0.5, -0.5, 0.5)  # (x, y, z, w)
WEDGE_RANGE_M = 6.0  # how far a sector wedge is drawn ahead of the vehicle
WEDGE_STEPS = 4  # arc segments per wedge


def occupancy_rgba(occupancy: float, blocked: bool = False, alpha: float = 0.45
                   ) -> tuple[float, float, float, float]:
    """Green (free) through yellow to red (occupied); blocked sectors full red."""
    if blocked:
        return (0.9, 0.05, 0.05, alpha + 0.2)
    o = min(max(occupancy, 0.0), 1.0)
    return (min(1.0, 2 * o), min(1.0, 2 * (1 - o)), 0.1, alpha)


def sector_wedges(fused: tuple[float, ...], blocked: tuple[bool, ...], hfov_rad: float,
                  range_m: float = WEDGE_RANGE_M) -> list[tuple[np.ndarray, tuple]]:
    """Per sector a flat triangle fan in base_link (z = 0): (N x 3 triangle-list points,
    rgba). The wedge's length shrinks with the fused occupancy so the free way stands out."""
    m = len(fused)
    edges = edge_bearings_rad(m, hfov_rad)
    top = max(max(fused), 1e-9)
    out = []
    for k in range(m):
        length = range_m * (1.0 - 0.7 * fused[k] / top) if not blocked[k] else range_m * 0.25
        arc = np.linspace(edges[k], edges[k + 1], WEDGE_STEPS + 1)
        pts = []
        for a, b in itertools.pairwise(arc):
            pts += [(0.0, 0.0, 0.0), (length * math.cos(a), length * math.sin(a), 0.0),
                    (length * math.cos(b), length * math.sin(b), 0.0)]
        out.append((np.array(pts), occupancy_rgba(fused[k] / top, blocked[k])))
    return out


def sector_boundary_columns(sectors: int, width_px: int, hfov_rad: float) -> np.ndarray:
    """The image columns of the M + 1 sector edges (left to right): the image overlay."""
    return column_of_bearing(edge_bearings_rad(sectors, hfov_rad), width_px, hfov_rad)


def scan_for_view(angle_min_rad: float, increment_rad: float, ranges_m: np.ndarray
                  ) -> tuple[float, float, list[float]]:
    """A LaserScan's start/end angle and ranges, "no return" (0, NaN, inf) as 0 (which
    Foxglove's scan renderer skips)."""
    r = np.asarray(ranges_m, dtype=np.float64)
    r = np.where(np.isfinite(r) & (r > 0), r, 0.0)
    return angle_min_rad, angle_min_rad + increment_rad * (len(r) - 1), r.tolist()


@dataclass
class TrackLine:
    """The vehicle's recent path in the world, for a line in the 3-D scene."""

    max_points: int = 2000
    min_step_m: float = 0.1

    def __post_init__(self) -> None:
        self.points: deque[tuple[float, float, float]] = deque(maxlen=self.max_points)

    def add(self, xyz: tuple[float, float, float]) -> bool:
        """Append when the vehicle moved on; True when the path changed."""
        if self.points and math.dist(self.points[-1], xyz) < self.min_step_m:
            return False
        self.points.append(tuple(float(v) for v in xyz))  # type: ignore[arg-type]
        return True


class DropCounter:
    """A bounded queue's bookkeeping: the recorder drops rather than blocks the bus."""

    def __init__(self) -> None:
        self.received = self.written = self.dropped = self.bytes_written = 0
        self.unknown = 0  # envelopes of an unknown version or type, kept raw, not viewed

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)
