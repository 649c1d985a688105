"""Escape from traps (``planner.escape``): a bugtrap's U, a dead end in town.

No local choice leaves a U that opens away from the goal: every course towards the goal
ends at its back wall. When the distance to the goal has not shrunk by
``STALL_PROGRESS_M`` in ``STALL_WINDOW_S``, the desired course comes from a wavefront over
the distance field's free cells towards the goal (:func:`wavefront_course`): the way out
along the walls, until the vehicle is ``ESCAPE_EXIT_GAIN_M`` closer to the goal than where
it got stuck, or ``ESCAPE_MAX_S`` have passed.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from services.planner.memory import GRID_RES_M, DistanceField

STALL_WINDOW_S = 4.0
STALL_PROGRESS_M = 1.0
ESCAPE_MAX_S = 20.0
ESCAPE_EXIT_GAIN_M = 1.0
WAVEFRONT_EVERY_S = 0.5
WAVEFRONT_RES_M = 0.4
WAVEFRONT_LOOK_M = 2.0  # the escape course points at the best cell this far away


def relax_8(cost: np.ndarray, free: np.ndarray, step_m: float, diag_m: float,
            max_sweeps: int) -> np.ndarray:
    """Each free cell's cheapest cost over its 8 neighbours (``step_m`` across an edge,
    ``diag_m`` a corner), from ``cost``'s seeds, swept until nothing changes (at most
    ``max_sweeps``); non-free cells are inf. Every sweep relaxes each cell against its
    neighbours' costs from the sweep before, as a full-grid sweep would, but only over
    the cells round those the sweep before changed: no other cell can change (about
    half the time of sweeping the whole grid, and the same figures)."""
    n_rows, n_cols = cost.shape
    padded = np.full((n_rows + 2, n_cols + 2), np.inf)  # inf round the grid: no neighbour
    padded[1:-1, 1:-1] = cost
    r0, r1, c0, c1 = 0, n_rows, 0, n_cols  # the cells that may change in this sweep
    for _ in range(max_sweeps):
        w = padded[r0:r1 + 2, c0:c1 + 2]  # those cells and one round them
        edge, corner = w + step_m, w + diag_m
        # min is exact: the eight neighbours may be grouped in any order
        best = np.minimum(edge[1:-1, :-2], edge[1:-1, 2:])
        np.minimum(best, edge[:-2, 1:-1], out=best)
        np.minimum(best, edge[2:, 1:-1], out=best)
        across = np.minimum(corner[:, :-2], corner[:, 2:])
        np.minimum(best, across[:-2], out=best)
        np.minimum(best, across[2:], out=best)
        old = w[1:-1, 1:-1]
        new = np.minimum(old, best)
        new[~free[r0:r1, c0:c1]] = np.inf
        changed = new != old
        if not changed.any():
            break
        padded[r0 + 1:r1 + 1, c0 + 1:c1 + 1] = new
        rows, cols = np.flatnonzero(changed.any(axis=1)), np.flatnonzero(changed.any(axis=0))
        r0, r1 = max(r0 + rows[0] - 1, 0), min(r0 + rows[-1] + 2, n_rows)
        c0, c1 = max(c0 + cols[0] - 1, 0), min(c0 + cols[-1] + 2, n_cols)
    return padded[1:-1, 1:-1]


def relax_8_full_grid(cost: np.ndarray, free: np.ndarray, step_m: float, diag_m: float,
                      max_sweeps: int) -> np.ndarray:
    """:func:`relax_8` done plainly, every cell each sweep: the reference it is checked and
    timed against (``benchmarks/perception.py``)."""
    n, m = cost.shape
    for _ in range(max_sweeps):
        pad = np.pad(cost, 1, constant_values=np.inf)
        new = cost.copy()
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                if di or dj:
                    c = diag_m if di and dj else step_m
                    np.minimum(new, pad[1 + di:n + 1 + di, 1 + dj:m + 1 + dj] + c, out=new)
        new[~free] = np.inf
        if np.array_equal(new, cost):
            break
        cost = new
    return cost


def wavefront_course(field: DistanceField, pos: np.ndarray, goal: np.ndarray,
                     clear_m: float) -> float | None:
    """The course out of a trap: the direction of the shortest way to the goal over the
    field's free cells (those ``clear_m`` from every return), the cells at its edge
    starting at their straight distance to the goal. None when no free way leaves."""
    k = round(WAVEFRONT_RES_M / GRID_RES_M)
    n = field.n // k
    coarse = field.dist[: n * k, : n * k].reshape(n, k, n, k).min(axis=(1, 3))
    free = coarse >= clear_m
    res = WAVEFRONT_RES_M
    gx, gy = np.meshgrid(field.origin[0] + (np.arange(n) + 0.5) * res,
                         field.origin[1] + (np.arange(n) + 0.5) * res)  # [row = y, col = x]
    cost = np.full((n, n), np.inf)
    edge = np.zeros((n, n), bool)
    edge[0, :] = edge[-1, :] = edge[:, 0] = edge[:, -1] = True
    gi = np.floor((goal - field.origin) / res).astype(int)
    if ((gi >= 0) & (gi < n)).all():
        edge[gi[1], gi[0]] = True
    seed = edge & free
    cost[seed] = np.hypot(gx[seed] - goal[0], gy[seed] - goal[1])
    cost = relax_8(cost, free, res, res * math.sqrt(2), 4 * n)
    # the best cell on a ring around the vehicle
    ring = np.hypot(gx - pos[0], gy - pos[1])
    near = (np.abs(ring - WAVEFRONT_LOOK_M) < res) & np.isfinite(cost)
    if not near.any():
        return None
    i = np.argmin(np.where(near, cost, np.inf))
    return math.atan2(gy.flat[i] - pos[1], gx.flat[i] - pos[0])


class Escape:
    """The stall detector and the escape course it sets while it lasts."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self._progress: deque[tuple[int, float]] = deque()  # (stamp, distance to the goal)
        # the window's least distance first, then each later one less than all after it
        # (distance, its count of appends): a min() over the window at every decision
        # cost more than the rest of the stall test at a vehicle's 100+ decisions a second
        self._lows: deque[tuple[float, int]] = deque()
        self._appended = 0
        self._since_ns: int | None = None
        self._entry_m = math.inf
        self._course: float | None = None
        self._wavefront_ns = -(10**18)

    def course(self, now_ns: int, dist_m: float, desired_rad: float, pos: np.ndarray,
               goal_xy: np.ndarray, field: DistanceField | None, clear_m: float
               ) -> tuple[float, bool]:
        """(the desired course, escaping) for this decision."""
        self._progress.append((now_ns, dist_m))
        while self._lows and self._lows[-1][0] >= dist_m:
            self._lows.pop()
        self._lows.append((dist_m, self._appended))
        self._appended += 1
        while self._progress and now_ns - self._progress[0][0] > STALL_WINDOW_S * 1e9:
            self._progress.popleft()
        while self._lows[0][1] < self._appended - len(self._progress):  # left the window
            self._lows.popleft()
        if self._since_ns is not None:
            elapsed = (now_ns - self._since_ns) / 1e9
            if dist_m < self._entry_m - ESCAPE_EXIT_GAIN_M or elapsed > ESCAPE_MAX_S:
                self._since_ns = None
                self._progress.clear()
                self._lows.clear()
                return desired_rad, False
        else:
            span = (self._progress[-1][0] - self._progress[0][0]) / 1e9
            stalled = span >= 0.95 * STALL_WINDOW_S and \
                self._progress[0][1] - self._lows[0][0] < STALL_PROGRESS_M
            if not stalled or field is None:
                return desired_rad, False
            self._since_ns = now_ns
            self._entry_m = dist_m
            self._course = None
            self._wavefront_ns = -(10**18)
        if field is not None and now_ns - self._wavefront_ns >= WAVEFRONT_EVERY_S * 1e9:
            self._wavefront_ns = now_ns
            course = wavefront_course(field, pos, goal_xy, clear_m)
            if course is not None:
                self._course = course
        return (self._course if self._course is not None else desired_rad), True
