"""VFH+, as a baseline (``planner.mode = vfh-plus``).

I. Ulrich and J. Borenstein, "VFH+: Reliable Obstacle Avoidance for Fast Mobile Robots",
ICRA 1998, the classic that PX4-Avoidance's 3DVFH* grew from, in its five stages:

1. the certainty grid, filled as VFH fills it (histogramic in-motion mapping: a cell a
   return falls in gains ``HIT``, up to ``C_MAX``; a cell a beam crossed loses ``MISS``);
2. the primary polar histogram over the active window (radius ``window_m``): every cell
   adds ``m = c^2 (a - b d^2)`` (``a - b d_max^2 = 1``) to each sector within
   ``gamma = arcsin(r_r+s / d)`` of its direction, the enlargement by the robot's radius
   and the safety distance;
3. the binary histogram, with the hysteresis of ``tau_low`` and ``tau_high``;
4. the masked histogram: sectors the vehicle cannot turn into without passing an
   occupied cell are blocked; the turning radius of a multicopter at speed ``v`` with a
   lateral acceleration ``a_lat`` is ``v^2 / a_lat``;
5. candidate directions from the valleys (a wide valley, more than ``s_max`` sectors,
   offers its borders' ``s_max / 2`` inner sectors and the target if inside; a narrow one
   its centre), chosen by ``g = mu1 D(c, k_t) + mu2 D(c, theta / alpha) +
   mu3 D(c, k_prev)``.

The speed is VFH's (Borenstein and Koren 1991): ``v = v_max (1 - min(h_c, h_m) / h_m)``
with ``h_c`` the primary density in the chosen direction; with every sector blocked the
vehicle stops. Sectors are world-fixed, as VFH's are. The paper sets its thresholds
experimentally for its robot; here ``tau_high`` is one fully certain cell at the window's
edge and ``tau_low`` half of it, so anything the lidar keeps seeing in the window blocks
its sectors and a spurious single return does not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from foam_common.sectors import polar_bearings_rad, wrap_angle

C_MAX = 15  # HIMM: certainty values 0..15, +3 a hit, -1 a miss
HIT, MISS = 3, 1


@dataclass(frozen=True)
class VfhParams:
    """VFH+'s parameters by the paper's symbols."""

    alpha_deg: float = 5.0  # sector width: n = 72 sectors
    cell_m: float = 0.1  # the certainty grid's resolution
    window_m: float = 1.6  # the active window's radius ((w_s - 1) / 2 cells, w_s = 33)
    robot_radius_m: float = 0.3  # r_r
    safety_m: float = 0.1  # d_s
    s_max: int = 16  # sectors: a valley wider than this is wide
    mu1: float = 5.0  # target direction
    mu2: float = 2.0  # current direction
    mu3: float = 2.0  # previous choice
    lateral_accel_m_s2: float = 3.0  # the vehicle's turn (MPC_ACC_HOR, WPNAV_ACCEL's order)
    h_m_factor: float = 4.0  # h_m in units of tau_high: the density that stops the vehicle


# the paper's values (its window is VFH's 33 cells); and what a user flying a quadcopter
# through a forest at speed would set: a window reaching past the stopping distance at
# 4.5-10 m/s (8 m, 0.2 m cells to keep the grid small) and the safety distance foam keeps
VFH_PARAMS = {"paper": VfhParams(),
              "forest": VfhParams(cell_m=0.2, window_m=8.0, safety_m=0.25)}


@dataclass
class CertaintyGrid:
    """A square certainty grid around the vehicle that scrolls with it (world cells)."""

    p: VfhParams
    half_cells: int = field(init=False)
    origin: np.ndarray = field(init=False)  # world cell index of grid[0, 0]
    c: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.half_cells = math.ceil(self.p.window_m / self.p.cell_m) + 2
        n = 4 * self.half_cells + 1  # room to move before a recentre
        self.c = np.zeros((n, n), np.int16)
        self.origin = np.array([-(n // 2), -(n // 2)])

    def _recentre(self, cell: np.ndarray) -> None:
        n = self.c.shape[0]
        local = cell - self.origin
        if np.all(local >= self.half_cells) and np.all(local < n - self.half_cells):
            return
        new_origin = cell - n // 2
        shift = new_origin - self.origin
        moved = np.zeros_like(self.c)
        if np.all(np.abs(shift) < n):  # a jump past the whole grid keeps nothing of it
            src = [slice(max(0, s), n + min(0, s)) for s in shift]
            dst = [slice(max(0, -s), n - max(0, s)) for s in shift]
            moved[dst[0], dst[1]] = self.c[src[0], src[1]]
        self.c, self.origin = moved, new_origin

    def cell_of(self, xy: np.ndarray) -> np.ndarray:
        return np.floor(np.asarray(xy) / self.p.cell_m).astype(np.int64)

    def update(self, pos: np.ndarray, yaw_rad: float, polar_range_m: np.ndarray,
               max_range_m: float) -> None:
        """One scan: the window's cells a beam crossed lose MISS, those a return falls in
        gain HIT (HIMM)."""
        r = np.asarray(polar_range_m, np.float64)
        k = r.size
        ii, jj, centres = self.window_cells(pos)
        rel = centres - pos
        d = np.hypot(rel[:, 0], rel[:, 1])
        bearing = wrap_angle(np.arctan2(rel[:, 1], rel[:, 0]) - yaw_rad)
        beam = np.floor((bearing + math.pi) / (2 * math.pi) * k).astype(int) % k
        seen = np.where(np.isfinite(r[beam]), r[beam], max_range_m)
        crossed = d < seen - self.p.cell_m
        self.c[ii[crossed], jj[crossed]] = np.maximum(self.c[ii[crossed], jj[crossed]] - MISS, 0)
        hit = np.isfinite(r) & (r <= max_range_m)
        b = polar_bearings_rad(k)[hit] + yaw_rad
        pts = pos + r[hit, None] * np.stack([np.cos(b), np.sin(b)], axis=1)
        local = self.cell_of(pts) - self.origin
        n = self.c.shape[0]
        inside = np.all((local >= 0) & (local < n), axis=1)
        local = np.unique(local[inside], axis=0)
        self.c[local[:, 0], local[:, 1]] = np.minimum(self.c[local[:, 0], local[:, 1]] + HIT,
                                                      C_MAX)

    def window_cells(self, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Grid indices and world centres of the active window's cells."""
        self._recentre(self.cell_of(pos))
        centre = self.cell_of(pos) - self.origin
        h = math.ceil(self.p.window_m / self.p.cell_m)
        off = np.arange(-h, h + 1)
        ii, jj = np.meshgrid(centre[0] + off, centre[1] + off, indexing="ij")
        ii, jj = ii.ravel(), jj.ravel()
        centres = (np.stack([ii, jj], axis=1) + self.origin + 0.5) * self.p.cell_m
        inside = np.hypot(*(centres - pos).T) <= self.p.window_m
        return ii[inside], jj[inside], centres[inside]


@dataclass(frozen=True)
class VfhChoice:
    course_rad: float
    speed_m_s: float
    reason: str


def angular_distance(a: np.ndarray | int, b: np.ndarray | int, n: int) -> np.ndarray:
    """The paper's Delta: sectors between two sector indices, the short way round."""
    d = np.abs(np.asarray(a) - np.asarray(b)) % n
    return np.minimum(d, n - d)


@dataclass
class VfhPlus:
    """The grid, the binary histogram's memory and the previous choice."""

    p: VfhParams
    grid: CertaintyGrid = field(init=False)
    binary: np.ndarray = field(init=False)
    previous: int | None = None

    def __post_init__(self) -> None:
        self.grid = CertaintyGrid(self.p)
        self.binary = np.zeros(self.sectors, bool)

    @property
    def sectors(self) -> int:
        return round(360.0 / self.p.alpha_deg)

    @property
    def tau_high(self) -> float:
        return float(C_MAX * C_MAX)

    def primary(self, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The primary polar histogram, and the occupied cells' directions and distances."""
        p, n = self.p, self.sectors
        ii, jj, centres = self.grid.window_cells(pos)
        c = self.grid.c[ii, jj].astype(np.float64)
        occ = c > 0
        rel = centres[occ] - pos
        d = np.maximum(np.hypot(rel[:, 0], rel[:, 1]), 1e-6)
        beta = np.arctan2(rel[:, 1], rel[:, 0])
        b = 1.0 / (p.window_m * p.window_m)  # a - b d_max^2 = 1 with a = 2
        m = c[occ] ** 2 * (2.0 - b * d * d)
        gamma = np.arcsin(np.clip((p.robot_radius_m + p.safety_m) / d, 0.0, 1.0))
        centres_rad = np.arange(n) * math.radians(p.alpha_deg)
        diff = np.abs(wrap_angle(centres_rad[None, :] - beta[:, None]))
        h = (m[:, None] * (diff <= gamma[:, None])).sum(axis=0)
        return h, beta, d

    def step(self, pos: np.ndarray, vel: np.ndarray, yaw_rad: float, goal: np.ndarray,
             v_max: float, polar_range_m: np.ndarray | None, max_range_m: float
             ) -> VfhChoice:
        p, n = self.p, self.sectors
        alpha = math.radians(p.alpha_deg)
        if polar_range_m is not None:
            self.grid.update(pos, yaw_rad, polar_range_m, max_range_m)
        h, beta, d = self.primary(pos)
        tau_high, tau_low = self.tau_high, 0.5 * self.tau_high
        self.binary = np.where(h > tau_high, True, np.where(h < tau_low, False, self.binary))
        speed = float(np.hypot(*vel))
        theta = math.atan2(vel[1], vel[0]) if speed > 0.3 else yaw_rad
        masked = self.binary | self._turn_mask(pos, theta, speed, beta, d)
        goal_rad = math.atan2(goal[1] - pos[1], goal[0] - pos[0])
        k_t = round(goal_rad / alpha) % n
        k_theta = round(theta / alpha) % n
        candidates = self._candidates(masked, k_t)
        if not candidates:
            return VfhChoice(theta, 0.0, "vfh+: every direction blocked, stopping")
        cost = [p.mu1 * angular_distance(c, k_t, n) + p.mu2 * angular_distance(c, k_theta, n)
                + (p.mu3 * angular_distance(c, self.previous, n) if self.previous is not None
                   else 0.0) for c in candidates]
        chosen = candidates[int(np.argmin(cost))]
        self.previous = chosen
        h_m = p.h_m_factor * tau_high
        v = v_max * (1.0 - min(float(h[chosen]), h_m) / h_m)
        return VfhChoice(wrap_angle(chosen * alpha), v, "vfh+")

    def _turn_mask(self, pos: np.ndarray, theta: float, speed: float, beta: np.ndarray,
                   d: np.ndarray) -> np.ndarray:
        """The sectors the vehicle's turn cannot reach: to the right of phi_r and to the
        left of phi_l, the limits the occupied cells on its turning circles set."""
        p, n = self.p, self.sectors
        alpha = math.radians(p.alpha_deg)
        r_turn = speed * speed / p.lateral_accel_m_s2
        rs = p.robot_radius_m + p.safety_m
        phi_l, phi_r = math.pi, -math.pi  # relative to theta; back direction = both limits
        if r_turn > 1e-3 and len(beta):
            rel = wrap_angle(beta - theta)
            cells = np.stack([d * np.cos(rel), d * np.sin(rel)], axis=1)  # heading frame
            left = np.hypot(cells[:, 0], cells[:, 1] - r_turn) < r_turn + rs
            right = np.hypot(cells[:, 0], cells[:, 1] + r_turn) < r_turn + rs
            if (left & (rel > 0)).any():
                phi_l = float(rel[left & (rel > 0)].min())
            if (right & (rel < 0)).any():
                phi_r = float(rel[right & (rel < 0)].max())
        rel_sector = wrap_angle(np.arange(n) * alpha - theta)
        return (rel_sector > phi_l) | (rel_sector < phi_r)

    def _candidates(self, masked: np.ndarray, k_t: int) -> list[int]:
        """The valleys' candidate sectors (paper, section 3.4)."""
        n, s_max = self.sectors, self.p.s_max
        if masked.all():
            return []
        if not masked.any():
            return [k_t]
        start = int(np.flatnonzero(masked)[0])  # walk from a blocked sector, round once
        out: list[int] = []
        run: list[int] = []
        for i in range(1, n + 1):
            k = (start + i) % n
            if not masked[k]:
                run.append(k)
                continue
            if run:
                k_r, width = run[0], len(run)  # right border (lowest angle), then CCW
                if width > s_max:
                    out += [(k_r + s_max // 2) % n, (k_r + width - 1 - s_max // 2) % n]
                    if k_t in run:
                        out.append(k_t)
                else:
                    out.append((k_r + width // 2) % n)
                run = []
        return out
