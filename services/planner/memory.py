"""What the ``foam`` planner remembers of the world: poses, profiles, the camera's obstacles.

The lidar tilts with the vehicle: accelerating at 7 m/s pitches the nose ~20 deg down and
the beams ahead meet the ground 5 m out, so one scan alone neither sees the tree at 8 m
nor the free space behind it. The planner therefore keeps the last ``SCAN_MEMORY_S`` of
profiles (the lidar's scans and the metric camera's views), each placed in the world with
the pose the vehicle had when it was taken, and computes a Euclidean distance field over
their returns once per new profile.

Beside a lidar, the camera's obstacles count only where the lidar is blind to them: it
saw free space at least ``LIDAR_BLIND_PAST_M`` past them (glass, a limb off its plane).
Where the lidar sees the obstacle too, its return places it to the centimetre and the
camera's point, ranged from parallax with metres of error, only narrowed the way (in
forest-dense, tuning seeds 1000-1009 at 4.5 m/s: speed ratio 0.48 -> 0.60, success 9 -> 10
of 10, the forest, limbs and glass unchanged). Without a lidar, all of them count.

The metric camera ranges a thin limb or a pane only now and then, and a vehicle that
stopped before one sees no parallax: its obstacles outlive their profile by
``camera_obstacle_memory_s``. That memory counts only while an obstacle is in the
camera's view, and one out of view is held up to ``camera_obstacle_hold_s`` when the
lidar was blind to it (a trunk the lidar sees it keeps seeing all round); while no lidar
measures, nothing is held (the camera's mis-ranged points would be kept too).

A lidar that stops measuring (its scans stale, or all beams without a measurement) leaves
its last scan's returns to the same memory once the scan is forgotten: the trunks it saw
stay obstacles for ``camera_obstacle_memory_s`` from that scan, while the camera, flying
alone, ranges them anew. Without them, the trunks round the vehicle were gone a second
after the fault, and the camera alone flew into one it had not ranged yet.

All numpy/OpenCV, time passed in.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence

import cv2
import numpy as np

from foam_common.config import PlannerConfig
from foam_common.frames import StepFilter
from foam_common.messages import SectorOccupancy, VehicleState
from foam_common.runtime import FUTURE_TOLERANCE_S
from foam_common.sectors import polar_bearings_rad, wrap_angle
from services.planner.movers import Movers
from services.planner.profiles import Profile, seen_past_m, split_at

GRID_RES_M = 0.2  # distance field cell
GRID_HALF_M = 24.0  # the field covers +-24 m around the newest profile's origin
STATE_HISTORY_S = 1.5  # poses kept to place a profile where it was taken
SCAN_MEMORY_S = 1.0  # profiles whose returns and sight still count (a static world)
LIDAR_BLIND_PAST_M = 2.5  # the lidar saw free this far past a camera obstacle: blind to it
# (a camera point short of a trunk's bark by less passes as the trunk; 1 -> 2.5 m made
# forest-dense 12 % faster at the same success)
LIDAR_BLIND_RANGE_M = 8.0  # camera obstacles this near are tested (far ones are less exact)
LIDAR_BLIND_SPREAD_BINS = 2  # the lidar's view beside the bearing counts too (a trunk's edge)
CARVE_PAST_M = 0.5  # a newer scan saw free this far past a remembered point: it is gone
CARVE_SPREAD_BINS = 1  # ... in its bin and either side of it
RUN_AHEAD_MAX_S = 0.1  # a pose is run ahead to a newer profile's stamp at most this far


class DistanceField:
    """Distance to the nearest return on a world-aligned grid around one profile's origin."""

    def __init__(self, points_xy: np.ndarray, origin_xy: np.ndarray) -> None:
        n = round(2 * GRID_HALF_M / GRID_RES_M)
        self.n, self.origin = n, origin_xy - GRID_HALF_M  # world xy of cell (0, 0)'s corner
        free = np.full((n, n), 255, np.uint8)
        if len(points_xy):
            ij = np.floor((points_xy - self.origin) / GRID_RES_M).astype(np.int64)
            i, j = ij[:, 0], ij[:, 1]
            inside = (i >= 0) & (i < n) & (j >= 0) & (j < n)
            free.ravel()[j[inside] * n + i[inside]] = 0  # rows are y
        self.empty = bool(free.all())
        if self.empty:
            self.dist = np.full((n, n), np.inf, np.float32)
        else:
            # cell centres to the nearest occupied cell centre; a return lies anywhere in
            # its cell, so half a cell's diagonal is taken off (never optimistic)
            self.dist = cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_5) * \
                GRID_RES_M - GRID_RES_M * 0.71

    def at(self, xy: np.ndarray) -> np.ndarray:
        """Distance at world points (..., 2); beyond the grid, the distance at its edge
        (a stop is never that long: the grid reaches 24 m)."""
        return self.at_xy(xy[..., 0], xy[..., 1])

    def at_xy(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """:meth:`at` of points given as their x and y (numpy loops over x, y pairs
        several times slower; np.maximum/np.minimum: np.clip's own checks cost more than
        the clipping here)."""
        n = self.n
        i = ((x - self.origin[0]) * (1.0 / GRID_RES_M)).astype(np.int64)
        j = ((y - self.origin[1]) * (1.0 / GRID_RES_M)).astype(np.int64)
        np.maximum(i, 0, out=i)
        np.minimum(i, n - 1, out=i)
        np.maximum(j, 0, out=j)
        np.minimum(j, n - 1, out=j)
        j *= n
        j += i
        return self.dist.ravel()[j]


class PoseHistory:
    """The vehicle's recent poses, to place a profile where it was taken, in the memory's
    frame: the estimate's, less every step it took that no flight could
    (:class:`~foam_common.frames.StepFilter`: a GPS glitch moves the estimate a metre
    between two states, and in its frame every remembered obstacle would move with it).
    The frame follows the vehicle's flight; the goal is moved into it."""

    def __init__(self) -> None:
        self._poses: deque[tuple[int, float, float, float]] = deque()
        self._steps = StepFilter()

    @property
    def steps(self) -> int:
        return self._steps.steps

    def note(self, state: VehicleState) -> None:
        self._steps.note(state)
        x, y = self.to_memory(state.position_enu_m[:2])
        self._poses.append((state.stamp_ns, x, y, state.yaw_rad))
        self._velocity = (state.velocity_enu_m_s[0], state.velocity_enu_m_s[1],
                          state.yaw_rate_rad_s)
        while self._poses and state.stamp_ns - self._poses[0][0] > STATE_HISTORY_S * 1e9:
            self._poses.popleft()

    def to_memory(self, xy: Sequence[float] | np.ndarray) -> np.ndarray:
        """A point of the estimate's frame in the memory's."""
        return self._steps.filtered(xy)

    @property
    def velocity_xy(self) -> tuple[float, float]:
        """The newest state's velocity."""
        return self._velocity[0], self._velocity[1]

    @property
    def newest(self) -> tuple[int, float, float, float] | None:
        """(stamp, x, y, yaw) of the newest pose."""
        return self._poses[-1] if self._poses else None

    def at(self, stamp_ns: int) -> tuple[float, float, float]:
        """(x, y, yaw) at ``stamp_ns``: between two poses interpolated (a scan de-skewed
        to its last sample, between two states), after the newest run ahead with its
        velocity (a state delivered late), before the oldest the oldest."""
        newest = self._poses[-1]
        if stamp_ns > newest[0]:
            ahead = min((stamp_ns - newest[0]) / 1e9, RUN_AHEAD_MAX_S)
            vx, vy, wz = self._velocity
            return newest[1] + vx * ahead, newest[2] + vy * ahead, newest[3] + wz * ahead
        after = newest
        for p in reversed(self._poses):
            if p[0] <= stamp_ns:
                if p[0] == stamp_ns or p is after:
                    return p[1], p[2], p[3]
                w = (stamp_ns - p[0]) / (after[0] - p[0])
                dyaw = (after[3] - p[3] + math.pi) % (2 * math.pi) - math.pi
                return (p[1] + w * (after[1] - p[1]), p[2] + w * (after[2] - p[2]),
                        p[3] + w * dyaw)
            after = p
        return after[1], after[2], after[3]


class CameraObstacles:
    """The camera's obstacles once their profile is forgotten (and a lost lidar's last
    returns), oldest first: where each is, when it was ranged, how long it has been in the
    camera's view since, and whether the hold may keep it out of view."""

    def __init__(self) -> None:
        self.points_xy = np.zeros((0, 2))
        self.ranged_ns = np.zeros(0, np.int64)
        self.in_view_s = np.zeros(0)
        self.holdable = np.zeros(0, bool)
        self._aged_to_ns: int | None = None  # the newest stamp their ages count to

    def add(self, profile: Profile) -> None:
        """The points of a camera profile that is being forgotten, or of the last scan of
        a lidar that stopped measuring (none held out of view)."""
        n = len(profile.points_xy)
        holdable = np.zeros(n, bool) if profile.lidar_blind is None else profile.lidar_blind
        self.points_xy = np.concatenate([self.points_xy, profile.points_xy])
        self.ranged_ns = np.concatenate([self.ranged_ns,
                                         np.full(n, profile.stamp_ns, np.int64)])
        self.in_view_s = np.concatenate([self.in_view_s, np.zeros(n)])
        self.holdable = np.concatenate([self.holdable, holdable])

    def keep(self, mask: np.ndarray) -> None:
        self.points_xy, self.ranged_ns = self.points_xy[mask], self.ranged_ns[mask]
        self.in_view_s, self.holdable = self.in_view_s[mask], self.holdable[mask]

    def age(self, newest_ns: int, pose: tuple[int, float, float, float] | None,
            hfov_rad: float, memory_s: float, hold_s: float) -> None:
        """Forget what is ``memory_s`` old; with ``hold_s``, that age counts only while
        a point is in the camera's view (from ``pose``: stamp, x, y, yaw), and a holdable
        point out of view is kept up to ``hold_s`` (what the camera does not look at it
        cannot range again: a pane beside a vehicle that hovers, turning, is still there
        when the nose comes round to it)."""
        age_ns = newest_ns - self.ranged_ns
        if hold_s <= 0:
            keep = age_ns <= memory_s * 1e9
        else:
            if self._aged_to_ns is not None and len(self.points_xy) and pose is not None:
                _, x, y, yaw = pose
                bearing = np.arctan2(self.points_xy[:, 1] - y, self.points_xy[:, 0] - x)
                in_view = np.abs(wrap_angle(bearing - yaw)) <= hfov_rad / 2
                step_s = max(0.0, (newest_ns - self._aged_to_ns) / 1e9)
                self.in_view_s = self.in_view_s + np.where(in_view, step_s, 0.0)
            kept_s = np.where(self.holdable, max(hold_s, memory_s), memory_s)
            keep = (self.in_view_s <= memory_s) & (age_ns <= kept_s * 1e9)
        self._aged_to_ns = newest_ns
        if not keep.all():
            self.keep(keep)


class ObstacleMemory:
    """The profiles of the last ``SCAN_MEMORY_S``, the camera's older obstacles, and the
    distance field over both."""

    def __init__(self, cfg: PlannerConfig, hfov_rad: float) -> None:
        self.cfg, self.hfov = cfg, hfov_rad
        self.reset()

    def reset(self) -> None:
        self.poses = PoseHistory()
        self.field: DistanceField | None = None
        self.profiles: deque[Profile] = deque()  # in stamp order, the newest last
        self.camera = CameraObstacles()
        self.movers = Movers()
        self._last_stamp: dict[str, int] = {}  # per sensor, its newest profile's stamp

    @property
    def lidar_profiles(self) -> list[Profile]:
        return [p for p in self.profiles if p.source == "lidar"]

    def returns(self) -> np.ndarray:
        """Every remembered obstacle point in the world (N, 2): the profiles' returns and
        the camera's older obstacles."""
        return np.concatenate([np.zeros((0, 2))] + [p.points_xy for p in self.profiles] +
                              [self.camera.points_xy])

    def update(self, occupancies: Sequence[SectorOccupancy]) -> None:
        """Remember each new profile and rebuild the field over the returns of every
        remembered one: a place either sensor sees an obstacle at is an obstacle."""
        newest_pose = self.poses.newest
        new = [o for o in occupancies if o.polar_range_m is not None and
               self._last_stamp.get(o.source) != o.stamp_ns and  # and not from before a
               (newest_pose is None or  # backward step of the clock
                o.stamp_ns <= newest_pose[0] + FUTURE_TOLERANCE_S * 1e9)]
        if not new:
            return
        for o in new:
            self._last_stamp[o.source] = o.stamp_ns
            self._remember(o)
        for o in new:
            if o.source == "lidar":
                scan = next(p for p in self.profiles if p.stamp_ns == o.stamp_ns and
                            p.source == "lidar")
                self.movers.update(scan, [p for p in self.lidar_profiles if p is not scan])
                self._carve(scan)
        newest = max(p.stamp_ns for p in self.profiles)
        while newest - self.profiles[0].stamp_ns > SCAN_MEMORY_S * 1e9:
            old = self.profiles.popleft()
            if len(old.points_xy) and (old.source == "camera" or not self.lidar_profiles):
                # a lidar scan with none newer is a lost lidar's last: its trunks stay,
                # as the camera's obstacles do, until the camera has ranged them again
                self.camera.add(old)
        cfg = self.cfg
        self.camera.age(newest, self.poses.newest, self.hfov, cfg.camera_obstacle_memory_s,
                        cfg.camera_obstacle_hold_s)
        self.field = DistanceField(self.returns(), self.profiles[-1].origin_xy)

    def _remember(self, occupancy: SectorOccupancy) -> None:
        x, y, yaw = self.poses.at(occupancy.stamp_ns)
        r = np.asarray(occupancy.polar_range_m, np.float64)
        k = r.size
        bearing = polar_bearings_rad(k) + yaw
        hit = np.isfinite(r) & (r < GRID_HALF_M * 1.5)
        pts = np.stack([x + r[hit] * np.cos(bearing[hit]), y + r[hit] * np.sin(bearing[hit])],
                       axis=1)
        seen = np.asarray(occupancy.polar_seen_m, np.float64) \
            if occupancy.polar_seen_m is not None else np.full(k, np.inf)
        blind = None
        if occupancy.source == "camera":
            blind = self._lidar_blind(pts)
            if self.lidar_profiles:  # beside a lidar: only what it is blind to
                pts, blind = pts[blind], blind[blind]
        # what it saw free: each bin up to its nearest return (behind it is unknown; the
        # return itself is kept at the margin through the field) or to the ground
        profile = Profile(occupancy.stamp_ns, pts, np.array([x, y]), yaw,
                          np.minimum(seen, r), occupancy.source, blind)
        i = len(self.profiles)
        while i and self.profiles[i - 1].stamp_ns > occupancy.stamp_ns:
            i -= 1
        self.profiles.insert(i, profile)

    def _lidar_blind(self, pts: np.ndarray) -> np.ndarray:
        """Per camera obstacle (world points): the newest lidar scan saw free space at
        least ``LIDAR_BLIND_PAST_M`` past it, within ``LIDAR_BLIND_RANGE_M``. All False
        without a lidar scan: there is nothing to ask."""
        lidars = self.lidar_profiles
        if not lidars or not len(pts):
            return np.zeros(len(pts), bool)
        past_m = seen_past_m(lidars[-1], pts, LIDAR_BLIND_SPREAD_BINS)
        near = np.hypot(*(pts - lidars[-1].origin_xy).T) <= LIDAR_BLIND_RANGE_M
        return near & (past_m >= LIDAR_BLIND_PAST_M)

    def _carve(self, scan: Profile) -> None:
        """Forget the older lidar returns a newer scan saw free space well past
        (``CARVE_PAST_M``): a mover's old places, a point an estimate's error misplaced.
        The camera's points stay: what the camera alone sees (a pane, a limb off the scan
        plane) the lidar sees past by nature."""
        older = [(i, p) for i, p in enumerate(self.profiles) if p.stamp_ns < scan.stamp_ns
                 and p.source == "lidar" and len(p.points_xy)]
        if not older:
            return
        # all their points at once (per point: the same figures as one profile at a time)
        gone_all = seen_past_m(scan, np.concatenate([p.points_xy for _, p in older]),
                               CARVE_SPREAD_BINS) >= CARVE_PAST_M
        cuts = np.cumsum([len(p.points_xy) for _, p in older])[:-1]
        for (i, p), gone in zip(older, split_at(gone_all, cuts), strict=True):
            if gone.any():
                self.profiles[i] = p.keep(~gone)
