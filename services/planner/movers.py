"""Obstacles that move: found in the lidar's scans, followed, and flown around where they
will be.

Each new scan is cut into segments along its bearings (neighbouring returns at most
``CLUSTER_M`` apart). A segment where an older scan (``COMPARE_AFTER_S`` older at least,
up to the memory's second: a walker crosses its own width in a third of a second) saw
free space well past most of its inside (the points halfway to its centre;
``APPEARED_M`` past, more with the range: a bin is wider there; in its bin and either
side) was not there then: something moved in. A trunk's inside is solid from any
viewpoint, even where its edge, seen from elsewhere, curves out of the older view; a
trunk appears only from behind another, or out of the lidar's reach, which
``MOVER_RANGE_M`` keeps well inside. Segments are matched to the tracks whose prediction
lies nearest (within ``GATE_M`` plus what a mover could have moved); a mover's track
takes only segments that moved in (a mover that leaves the scan -- a drone the pitched
scan plane passes under -- would otherwise pass to the trunk beside its way and fly on as
that trunk). A track's velocity is the least-squares line through its centres over the
last ``HISTORY_S`` (the difference of two scans' centres carries both scans' noise over
a tenth of a second: metres a second). A track seen to have moved in at
``CONFIRM_UPDATES`` updates, at a speed of ``MOVING_M_S`` at least, is a mover: the
dynamic window keeps every candidate trajectory -- its stop and a dwell after it
included -- clear of where each mover will be at each instant
(:meth:`Movers.clearance`). A track not seen for ``FORGET_S`` is dropped. What the
memory keeps of a mover's old places the newer scans carve away (memory.py); this adds
where it will be.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from services.planner.profiles import Profile, seen_past_m, split_at

COMPARE_AFTER_S = 0.2  # a segment is compared with a scan at least this much older ...
COMPARE_WITHIN_M = 3.0  # ... taken this near (a heading's bias places what two scans far
#                         apart saw of one trunk a bias x their distance apart)
APPEARED_M = 0.3  # ... that saw free space this far past most of its points (plus
APPEARED_PER_M = 0.02  # this much a metre of range: a 1 deg bin is 0.17 m wide at 10 m)
MOVER_RANGE_M = 15.0  # segments further than this are not followed
CLUSTER_M = 0.5  # neighbouring returns of one segment lie at most this far apart
MAX_RADIUS_M = 1.0  # a larger segment is no mover (a wall)
MIN_POINTS = 3  # a segment of fewer is a trunk's edge as often as anything
GATE_M = 0.8  # a segment matches a track whose prediction is this near ...
MAX_SPEED_M_S = 8.0  # ... plus what a walker or a drone could have moved
HISTORY_S = 0.5  # the velocity is the straight line through its centres this long
CONFIRM_UPDATES = 2  # updates at which it was seen to have moved
MOVING_M_S = 0.5
FORGET_S = 0.6
TRAFFIC_TIMEOUT_S = 0.5  # another vehicle's own state older than this is not flown around
HOVER_M_S = 0.5  # a vehicle this slow is flown around by all, right of way or not ...
GIVE_WAY_BY_S = 2.0  # ... and one that has not given way this long before the two meet
GIVE_WAY_M = 0.6  # (their centres this near at their velocities: two radii, they touch)


@dataclass
class Track:
    position_xy: np.ndarray  # at ``stamp_ns``, the cluster's centre
    velocity_xy: np.ndarray
    radius_m: float
    stamp_ns: int
    updates: int = 1
    moved: int = 0  # updates at which its segment had moved
    seen: list[tuple[int, np.ndarray]] = field(default_factory=list)  # (stamp, centre)
    known: bool = False  # another vehicle of the fleet, where its own state says it is
    avoided: bool = True  # (known) flown around: it has the right of way over this
    # vehicle, hovers, or has not given way

    def at(self, t_ns: int) -> np.ndarray:
        return self.position_xy + self.velocity_xy * ((t_ns - self.stamp_ns) / 1e9)

    @property
    def moving(self) -> bool:
        return self.known or (self.moved >= CONFIRM_UPDATES and
                              float(np.hypot(*self.velocity_xy)) >= MOVING_M_S)


def median(x: np.ndarray) -> float:
    """``np.median`` of a short 1-D array to the same bit, without its overhead."""
    s = np.sort(x)
    n = len(s)
    if math.isnan(s[-1]):  # NaN sorts last; np.median gives NaN
        return math.nan
    return float(s[n // 2]) if n % 2 else (float(s[n // 2 - 1]) + float(s[n // 2])) / 2.0


def meets(rel_xy: np.ndarray, rel_v: np.ndarray) -> bool:
    """Whether two vehicles ``rel_xy`` apart, closing at ``rel_v``, come within
    ``GIVE_WAY_M`` of each other in the next ``GIVE_WAY_BY_S`` at these velocities."""
    vv = float(rel_v @ rel_v)
    t_s = min(max(-float(rel_xy @ rel_v) / vv, 0.0), GIVE_WAY_BY_S) if vv > 0 else 0.0
    return float(np.hypot(*(rel_xy + rel_v * t_s))) < GIVE_WAY_M


def fit_velocity(seen: list[tuple[int, np.ndarray]]) -> np.ndarray:
    """The least-squares slope of centres over their stamps."""
    t = np.array([s for s, _ in seen], float) / 1e9
    xy = np.array([c for _, c in seen])
    t -= t.mean()
    return (t @ (xy - xy.mean(axis=0))) / float(t @ t)


def segments(points_xy: np.ndarray) -> list[np.ndarray]:
    """A scan's returns (in bearing order) cut where neighbours lie ``CLUSTER_M`` apart."""
    if not len(points_xy):
        return []
    gap = np.hypot(*np.diff(points_xy, axis=0).T) > CLUSTER_M
    cuts = np.flatnonzero(gap) + 1
    parts = split_at(points_xy, cuts)
    if len(parts) > 1 and np.hypot(*(points_xy[0] - points_xy[-1])) <= CLUSTER_M:
        parts = [np.concatenate([parts[-1], parts[0]]), *parts[1:-1]]  # all round
    return parts


class Movers:
    """The tracks of what moves, from the lidar's scans, and the fleet's other vehicles
    from their own states (traffic: a 2-D lidar pitched forward at speed misses a flat
    drone a few metres ahead, the vehicle's own estimate does not)."""

    def __init__(self) -> None:
        self.tracks: list[Track] = []
        self.traffic: dict[str, Track] = {}
        self._not_given_way: set[str] = set()  # vehicles that should have, until they part

    def note_traffic(self, vid: str, xy: np.ndarray, velocity_xy: np.ndarray,
                     radius_m: float, stamp_ns: int, right_of_way: bool = True,
                     own: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """Vehicle ``vid`` at ``xy`` (the memory's frame) with its velocity at ``stamp_ns``;
        ``right_of_way``: this vehicle gives way to it; ``own``: this vehicle's position
        and velocity, against which one without the right of way is judged."""
        xy, velocity_xy = np.asarray(xy, float), np.asarray(velocity_xy, float)
        avoided = right_of_way or float(np.hypot(*velocity_xy)) < HOVER_M_S
        if not avoided and own is not None:
            rel_xy, rel_v = xy - own[0], velocity_xy - own[1]
            if float(rel_xy @ rel_v) >= 0:  # apart or parting: it gave way, or they passed
                self._not_given_way.discard(vid)
            elif meets(rel_xy, rel_v):  # avoided from now until they part
                self._not_given_way.add(vid)
            avoided = vid in self._not_given_way
        self.traffic[vid] = Track(xy, velocity_xy, radius_m, stamp_ns, known=True,
                                  avoided=avoided)
        self._forget_traffic(stamp_ns)

    def _forget_traffic(self, now_ns: int) -> None:
        self.traffic = {v: t for v, t in self.traffic.items()
                        if now_ns - t.stamp_ns <= TRAFFIC_TIMEOUT_S * 1e9}

    def update(self, scan: Profile, older: list[Profile]) -> None:
        """A new lidar scan (placed in the memory's frame) and the older ones."""
        self.tracks = [t for t in self.tracks if scan.stamp_ns - t.stamp_ns <= FORGET_S * 1e9]
        self._forget_traffic(scan.stamp_ns)
        base = [p for p in older if scan.stamp_ns - p.stamp_ns >= COMPARE_AFTER_S * 1e9 and
                np.hypot(*(p.origin_xy - scan.origin_xy)) <= COMPARE_WITHIN_M]
        found = []  # (centre, radius, range) of each segment that could be a mover
        insides = []
        for seg in segments(scan.points_xy):
            if len(seg) < MIN_POINTS:
                continue
            centre = seg.mean(axis=0)
            radius = float(np.hypot(*(seg - centre).T).max())
            rng = float(np.hypot(*(centre - scan.origin_xy)))
            if radius > MAX_RADIUS_M or rng > MOVER_RANGE_M:
                continue
            found.append((centre, radius, rng))
            # its inside (halfway to its centre): a static surface's inside is solid, a
            # mover's was free space before it moved in
            insides.append(centre + 0.5 * (seg - centre))
        if not found:
            return
        moved = [False] * len(found)
        if base:  # every inside against each older scan at once: the same figures per point
            pts = np.concatenate(insides)
            past = np.max([seen_past_m(b, pts, 1) for b in base], axis=0)
            cuts = np.cumsum([len(x) for x in insides])[:-1]
            moved = [median(p) >= APPEARED_M + APPEARED_PER_M * rng
                     for p, (_, _, rng) in zip(split_at(past, cuts), found, strict=True)]
        taken: set[int] = set()
        for (centre, radius, _), seen_moved in zip(found, moved, strict=True):
            best = self._match(centre, scan.stamp_ns, taken, seen_moved)
            if best is None:
                if seen_moved:  # a new track only for what is seen to move
                    self.tracks.append(Track(centre, np.zeros(2), radius, scan.stamp_ns,
                                             moved=1, seen=[(scan.stamp_ns, centre)]))
                    taken.add(len(self.tracks) - 1)
                continue
            t = self.tracks[best]
            t.seen = [(s_, c) for s_, c in t.seen
                      if scan.stamp_ns - s_ <= HISTORY_S * 1e9] + [(scan.stamp_ns, centre)]
            if scan.stamp_ns > t.seen[0][0]:  # two stamps at least
                t.velocity_xy = fit_velocity(t.seen)
            t.position_xy, t.radius_m, t.stamp_ns = centre, max(radius, 0.2), scan.stamp_ns
            t.updates += 1
            t.moved += int(seen_moved)
            taken.add(best)

    def _match(self, centre: np.ndarray, stamp_ns: int, taken: set[int],
               seen_moved: bool) -> int | None:
        best, best_d = None, np.inf
        for k, t in enumerate(self.tracks):
            if k in taken or (t.moving and not seen_moved):
                continue
            dt = (stamp_ns - t.stamp_ns) / 1e9
            d = float(np.hypot(*(t.at(stamp_ns) - centre)))
            if d <= GATE_M + MAX_SPEED_M_S * dt and d < best_d:
                best, best_d = k, d
        return best

    @property
    def moving(self) -> list[Track]:
        """What is flown around as moving: the confirmed movers, and the vehicles this one
        gives way to, hovers or has not given way (a vehicle whose planner is gone flies on
        for a second, then holds where it is)."""
        return [t for t in self.tracks if t.moving] + \
            [t for t in self.traffic.values() if t.avoided]

    def clearance(self, traj: np.ndarray, times_ns: np.ndarray) -> np.ndarray:
        """Per trajectory (C, K, 2) sampled at ``times_ns`` (C, K): the least distance to
        the surface of any mover where it will be then (+inf with none)."""
        out = np.full(traj.shape[0], np.inf)
        for t in self.moving:
            ahead_s = (times_ns - t.stamp_ns) / 1e9  # (C, K)
            # per component: numpy loops over x, y pairs several times slower
            at_x = t.position_xy[0] + t.velocity_xy[0] * ahead_s
            at_y = t.position_xy[1] + t.velocity_xy[1] * ahead_s
            d = np.hypot(traj[..., 0] - at_x, traj[..., 1] - at_y).min(axis=1) - t.radius_m
            out = np.minimum(out, d)
        return out
