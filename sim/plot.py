"""Pictures: a top-down map of a world with trajectories over it."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.patches import Circle, Polygon

from sim.worlds import World


def draw_world(ax: plt.Axes, world: World, mission: bool = True) -> None:
    for c in world.cylinders:
        ax.add_patch(Circle((c.x_m, c.y_m), c.radius_m, color="saddlebrown"))
    for b in world.boxes:
        cs, sn = np.cos(b.yaw_rad), np.sin(b.yaw_rad)
        pts = [(b.x_m + cs * x - sn * y, b.y_m + sn * x + cs * y)
               for x, y in ((-b.size_x_m / 2, -b.size_y_m / 2), (b.size_x_m / 2, -b.size_y_m / 2),
                            (b.size_x_m / 2, b.size_y_m / 2), (-b.size_x_m / 2, b.size_y_m / 2))]
        ax.add_patch(Polygon(pts, color="dimgray"))
    if mission:
        (sx, sy), (gx, gy) = world.start_xy_m, world.goal_xy_m
        ax.plot([sx, gx], [sy, gy], "k--", lw=0.8, label="start-goal line")
        ax.plot(sx, sy, "go", ms=8, label="start")
        ax.plot(gx, gy, "r*", ms=14, label="goal")
    x0, y0, x1, y1 = world.bounds_m
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")


def plot_episode(world: World, xy: np.ndarray, speed: np.ndarray, out: str | Path,
                 title: str = "", collision: Sequence[float] | None = None) -> Path:
    """The map, the path coloured by speed, and the collision point if any."""
    fig, ax = plt.subplots(figsize=(10, 5))
    draw_world(ax, world)
    if len(xy) > 1:
        seg = np.stack([xy[:-1], xy[1:]], axis=1)
        lc = LineCollection(seg, cmap="viridis", linewidths=2)
        lc.set_array(speed[:-1])
        ax.add_collection(lc)
        fig.colorbar(lc, ax=ax, label="speed [m/s]", shrink=0.8)
    if collision is not None:
        ax.plot(collision[0], collision[1], "rx", ms=14, mew=3, label="collision")
    ax.legend(loc="upper left", fontsize=8)
    return _save(fig, ax, title, out)


def plot_trajectories(world: World, runs: Sequence[tuple[np.ndarray, bool, str]],
                      out: str | Path, title: str = "") -> Path:
    """Several paths over one map; failures drawn red with an x at their end."""
    fig, ax = plt.subplots(figsize=(10, 5))
    draw_world(ax, world)
    for xy, ok, _label in runs:
        ax.plot(xy[:, 0], xy[:, 1], color="tab:blue" if ok else "tab:red", lw=1, alpha=0.7)
        if not ok and len(xy):
            ax.plot(xy[-1, 0], xy[-1, 1], "rx", ms=8, mew=2)
    return _save(fig, ax, title, out)


def plot_fleet(places: Sequence[World], runs: Sequence[tuple[np.ndarray, bool, str]],
               out: str | Path, title: str = "") -> Path:
    """A fleet's paths over one map, a colour per vehicle: each its start (dot), goal (star)
    and path, a failure's end an x."""
    fig, ax = plt.subplots(figsize=(7, 7))
    draw_world(ax, places[0], mission=False)
    for k, (place, (xy, ok, label)) in enumerate(zip(places, runs, strict=True)):
        colour = f"C{k % 10}"
        (sx, sy), (gx, gy) = place.start_xy_m, place.goal_xy_m
        ax.plot([sx, gx], [sy, gy], "--", color=colour, lw=0.6)
        ax.plot(sx, sy, "o", color=colour, ms=8)
        ax.plot(gx, gy, "*", color=colour, ms=14)
        ax.plot(xy[:, 0], xy[:, 1], color=colour, lw=1.5, label=label)
        if not ok and len(xy):
            ax.plot(xy[-1, 0], xy[-1, 1], "x", color="red", ms=10, mew=2.5)
    ax.legend(loc="upper left", fontsize=8)
    return _save(fig, ax, title, out)


def _save(fig: plt.Figure, ax: plt.Axes, title: str, out: str | Path) -> Path:
    ax.set_title(title)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return out
