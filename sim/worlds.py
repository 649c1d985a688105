"""The worlds: obstacles, start, goal and altitude, deterministic from a seed.

The geometry is sim/geometry.py. Built-in worlds:

- ``pole``: the paper's outdoor test, one pole in an open field between start and goal.
- ``forest``: the reference forest for comparisons with published work: trees on a
  5 m grid jittered by +-2.5 m (about one per 25 m^2), trunk radius 0.15-0.4 m, a 40 m
  course; ``forest-dense`` is a 3 m grid jittered by +-1.5 m (about one per 9 m^2).
- ``forest-limbs``: the forest with branches at flight height (a 2-D lidar misses them).
- ``glass``: rows of glass panes across the way (a lidar sees through them).
- ``forest-movers``: the forest with walkers crossing the course on trails and a drone
  crossing it at flight height, moving whether or not the vehicle is in their way.
- ``bugtrap``: a U-shaped wall open away from the goal, with the start inside it.
- ``town``: box buildings along streets, the goal across town.
- ``crossing``: a round forest with places for a fleet on its edge, each vehicle's goal
  across the middle from its start, where they all meet (:func:`place_vehicles`).
- a file: TOML or JSON (see ``sim/worlds/example.toml``).
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np

from sim.geometry import (
    TRUNK_HEIGHT_M,
    Box,
    Cylinder,
    Limb,
    Mover,
    World,
)

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

CLEAR_ZONE_M = 3.0  # no tree within this of the start or the goal
LIMB_CLEAR_M = 2.0  # no limb this close to the start or the goal


# ---------------------------------------------------------------- builders


def pole(seed: int = 0, course_m: float = 30.0) -> World:
    """One 0.1 m pole in an open field, 1/2 of the way, a little off the line."""
    rng = np.random.default_rng(seed)
    offset = float(rng.uniform(-0.3, 0.3))
    return World(name="pole", seed=seed, start_xy_m=(0.0, 0.0), start_yaw_rad=0.0,
                 goal_xy_m=(course_m, 0.0),
                 cylinders=(Cylinder(course_m / 2, offset, 0.1, 6.0, "stripes"),),
                 bounds_m=(-5.0, -12.0, course_m + 5, 12.0))


def forest(seed: int = 0, grid_m: float = 5.0, jitter_m: float = 2.5,
           course_m: float = 40.0, name: str = "forest",
           radius_range_m: tuple[float, float] = (0.15, 0.4)) -> World:
    """Trees on a jittered grid around a straight course along +x."""
    rng = np.random.default_rng(seed)
    margin = 10.0
    xs = np.arange(-margin, course_m + margin + 1e-9, grid_m)
    ys = np.arange(-margin - grid_m, margin + grid_m + 1e-9, grid_m)
    start, goal = (0.0, 0.0), (course_m, 0.0)
    trees = []
    for gx in xs:
        for gy in ys:
            x = float(gx + rng.uniform(-jitter_m, jitter_m))
            y = float(gy + rng.uniform(-jitter_m, jitter_m))
            r = float(rng.uniform(*radius_range_m))
            if min(math.dist((x, y), start), math.dist((x, y), goal)) < CLEAR_ZONE_M + r:
                continue
            trees.append(Cylinder(x, y, r, TRUNK_HEIGHT_M, "bark"))
    # a random heading at the start, as in the paper's problem definition (within +-30 deg)
    yaw = float(rng.uniform(-math.pi / 6, math.pi / 6))
    return World(name=name, seed=seed, start_xy_m=start, start_yaw_rad=yaw, goal_xy_m=goal,
                 cylinders=tuple(trees),
                 bounds_m=(-margin, -margin - grid_m, course_m + margin, margin + grid_m),
                 extra={"grid_m": grid_m, "jitter_m": jitter_m})


def forest_limbs(seed: int = 0) -> World:
    """The forest with branches at flight height: a 2-D lidar's plane misses them.

    Each tree within 6 m of the course puts out, with probability 0.7, a horizontal limb
    1.5-3 m long in a random direction, 0.16 m thick, its axis 0.2-0.32 m above or
    0.1-0.3 m below the vehicle's centre at the flight altitude: inside the vehicle's
    0.3 m collision radius, outside the level scan plane (the lidar sits 0.08 m above the
    centre). Only a pitch or roll of several degrees sweeps the plane across a limb, and
    then for a moment and a few metres ahead.
    """
    base = forest(seed, name="forest-limbs")
    rng = np.random.default_rng(seed + 1_000_003)
    limbs = []
    for c in base.cylinders:
        if abs(c.y_m) > 6.0 or rng.random() > 0.7:
            continue
        above = rng.random() < 0.5
        dz = float(rng.uniform(0.2, 0.32) if above else -rng.uniform(0.1, 0.3))
        yaw = float(rng.uniform(-math.pi, math.pi))
        limb = Limb(c.x_m + c.radius_m * 0.5 * math.cos(yaw),
                    c.y_m + c.radius_m * 0.5 * math.sin(yaw), base.altitude_m + dz, yaw,
                    float(rng.uniform(1.5, 3.0)) + c.radius_m * 0.5)
        # the start and the goal stay clear, as in every world
        if min(limb.distance_m(*base.start_xy_m, base.altitude_m),
               limb.distance_m(*base.goal_xy_m, base.altitude_m)) < LIMB_CLEAR_M:
            continue
        limbs.append(limb)
    return dataclasses.replace(base, _cache={}, limbs=tuple(limbs),
                               extra={**base.extra, "limbs": len(limbs)})


def glass(seed: int = 0, course_m: float = 40.0) -> World:
    """Glass panes across the way, which a lidar sees through.

    Rows of panes 3 m tall and 3-6 m wide every 7 m along the course, each row's panes
    with gaps of 2.5-4 m between them at a random lateral offset, so the straight line is
    blocked several times. Glass returns nothing to a lidar's beam (it passes through to
    whatever stands behind); the sim renders the panes with the dot-and-frame markings of
    bird-safe glass, which is what a camera finds corners on. Clear glass without
    markings is invisible to both sensors: not modelled.
    """
    rng = np.random.default_rng(seed)
    boxes = []
    for x in np.arange(7.0, course_m - 4.0, 7.0):
        y = float(rng.uniform(-6.0, 0.0)) - 8.0
        while y < 10.0:
            width = float(rng.uniform(3.0, 6.0))
            boxes.append(Box(float(x + rng.uniform(-1.0, 1.0)), y + width / 2, 0.06, width, 3.0,
                             float(rng.uniform(-0.3, 0.3)), "glass", lidar_transparent=True))
            y += width + float(rng.uniform(2.5, 4.0))
    yaw = float(rng.uniform(-math.pi / 6, math.pi / 6))
    return World(name="glass", seed=seed, start_xy_m=(0.0, 0.0), start_yaw_rad=yaw,
                 goal_xy_m=(course_m, 0.0), boxes=tuple(boxes),
                 bounds_m=(-10.0, -15.0, course_m + 10.0, 15.0))


WALKER_TRAIL_M = 0.8  # no trunk this close to a walker's track
MOVERS_ALTITUDE_M = 1.5  # low enough that the scan plane (and the vehicle) meets a walker


def forest_movers(seed: int = 0) -> World:
    """The forest with four walkers crossing the course on trails (1.2-1.6 m/s, 1.7-1.9 m
    tall) and a drone crossing it at flight height (3.5-5 m/s), flown at 1.5 m so that the
    walkers stand in the scan plane (1.58 m) and in the way. They move whether or not the vehicle
    is in their way: each pass is a chance to be hit."""
    base = forest(seed, name="forest-movers")
    rng = np.random.default_rng(seed + 2_000_003)
    movers = []
    for x in (8.0, 16.0, 24.0, 32.0):
        x0 = x + float(rng.uniform(-2.0, 2.0))
        x1 = x0 + float(rng.uniform(-3.0, 3.0))
        length = math.hypot(x1 - x0, 20.0)
        movers.append(Mover("walker", x0, -10.0, x1, 10.0, float(rng.uniform(1.2, 1.6)), 0.25,
                            height_m=float(rng.uniform(1.7, 1.9)),
                            phase_m=float(rng.uniform(0, 2 * length))))
    xd = float(rng.uniform(15.0, 25.0))
    movers.append(Mover("drone", xd, -12.0, xd + float(rng.uniform(-4.0, 4.0)), 12.0,
                        float(rng.uniform(3.5, 5.0)), 0.3, z_m=MOVERS_ALTITUDE_M,
                        phase_m=float(rng.uniform(0.0, 48.0))))

    def on_a_track(c: Cylinder) -> bool:
        return any(_segment_distance(c.x_m, c.y_m, m) < WALKER_TRAIL_M + c.radius_m
                   for m in movers)

    trees = tuple(c for c in base.cylinders if not on_a_track(c))
    return dataclasses.replace(base, _cache={}, cylinders=trees, movers=tuple(movers),
                               altitude_m=MOVERS_ALTITUDE_M)


def _segment_distance(x: float, y: float, m: Mover) -> float:
    dx, dy = m.x1_m - m.x0_m, m.y1_m - m.y0_m
    t = min(max(((x - m.x0_m) * dx + (y - m.y0_m) * dy) / max(dx * dx + dy * dy, 1e-12), 0.0),
            1.0)
    return math.hypot(x - m.x0_m - t * dx, y - m.y0_m - t * dy)


def forest_dense(seed: int = 0, course_m: float = 40.0) -> World:
    return forest(seed, grid_m=3.0, jitter_m=1.5, course_m=course_m, name="forest-dense")


def bugtrap(seed: int = 0) -> World:
    """A U of walls around the start, open away from the goal (the goal lies at +x)."""
    rng = np.random.default_rng(seed)
    depth, width, t, h = 6.0, 8.0, 0.3, 4.0
    jitter = float(rng.uniform(-0.5, 0.5))
    back_x = 3.0 + jitter  # the closed side, between start and goal
    boxes = (
        Box(back_x, 0.0, t, width, h),  # facing the vehicle
        Box(back_x - depth / 2, width / 2, depth, t, h),  # left arm
        Box(back_x - depth / 2, -width / 2, depth, t, h),  # right arm
    )
    return World(name="bugtrap", seed=seed, start_xy_m=(0.0, 0.0), start_yaw_rad=0.0,
                 goal_xy_m=(20.0, 0.0), boxes=boxes, bounds_m=(-12.0, -12.0, 25.0, 12.0))


def town(seed: int = 0) -> World:
    """Blocks of buildings on a street grid; the goal lies diagonally across town."""
    rng = np.random.default_rng(seed)
    block, street = 10.0, 6.0
    boxes = []
    pitch = block + street
    for i in range(3):
        for j in range(-1, 2):
            cx = street / 2 + block / 2 + i * pitch + 2.0
            cy = j * pitch
            sx = float(rng.uniform(0.6, 1.0)) * block
            sy = float(rng.uniform(0.6, 1.0)) * block
            boxes.append(Box(cx, cy, sx, sy, float(rng.uniform(5, 15)), 0.0, "brick"))
    goal = (3 * pitch + 4.0, float(rng.choice([-1, 1])) * pitch / 2)
    return World(name="town", seed=seed, start_xy_m=(0.0, -pitch / 2), start_yaw_rad=0.0,
                 goal_xy_m=goal, boxes=tuple(boxes), bounds_m=(-6.0, -30.0, 56.0, 30.0))


CROSSING_RADIUS_M = 20.0  # the ring the fleet starts on: a 40 m course, as in the forest
FLEET_MAX = 8


def crossing(seed: int = 0) -> World:
    """A round forest (the forest's 5 m grid jittered by +-2.5 m) inside and around a ring
    of radius 20 m kept clear for 3 m either side: the fleet starts on the ring, evenly
    spaced, each vehicle's goal across the middle from its start, so that they all meet
    there. One vehicle flies the first place."""
    rng = np.random.default_rng(seed)
    ring, grid, jitter = CROSSING_RADIUS_M, 5.0, 2.5
    reach = ring + 8.0
    trees = []
    for gx in np.arange(-reach, reach + 1e-9, grid):
        for gy in np.arange(-reach, reach + 1e-9, grid):
            x = float(gx + rng.uniform(-jitter, jitter))
            y = float(gy + rng.uniform(-jitter, jitter))
            r = float(rng.uniform(0.15, 0.4))
            if abs(math.hypot(x, y) - ring) < CLEAR_ZONE_M + r or math.hypot(x, y) > reach:
                continue
            trees.append(Cylinder(x, y, r, TRUNK_HEIGHT_M, "bark"))
    phase = float(rng.uniform(-math.pi, math.pi))
    # each place's heading at the start: toward its goal within +-30 deg, as in the forest
    yaws = tuple(float(v) for v in rng.uniform(-math.pi / 6, math.pi / 6, FLEET_MAX))
    start = (ring * math.cos(phase), ring * math.sin(phase))
    return World(name="crossing", seed=seed, start_xy_m=start,
                 start_yaw_rad=phase + math.pi + yaws[0], goal_xy_m=(-start[0], -start[1]),
                 cylinders=tuple(trees), bounds_m=(-reach, -reach, reach, reach),
                 extra={"ring_m": ring, "phase_rad": phase, "yaw_offsets_rad": yaws})


def place_vehicles(world: World, count: int) -> list[World]:
    """The world as each of ``count`` vehicles flies it (its start, heading and goal): on
    ``crossing``, evenly round the ring, each goal across the middle; any other world
    has a place for one."""
    if count == 1:
        return [world]
    if "ring_m" not in world.extra:
        raise ValueError(f"world {world.name!r} has a place for one vehicle; a fleet "
                         f"flies crossing")
    if not 1 <= count <= FLEET_MAX:
        raise ValueError(f"{count} vehicles: crossing has places for 1 to {FLEET_MAX}")
    ring, phase = world.extra["ring_m"], world.extra["phase_rad"]
    out = []
    for k in range(count):
        a = phase + 2 * math.pi * k / count
        start = (ring * math.cos(a), ring * math.sin(a))
        out.append(dataclasses.replace(
            world, start_xy_m=start, goal_xy_m=(-start[0], -start[1]),
            start_yaw_rad=a + math.pi + world.extra["yaw_offsets_rad"][k]))
    return out


BUILDERS = {
    "pole": pole,
    "forest": forest,
    "forest-dense": forest_dense,
    "forest-limbs": forest_limbs,
    "forest-movers": forest_movers,
    "glass": glass,
    "bugtrap": bugtrap,
    "town": town,
    "crossing": crossing,
}


def from_file(path: str | Path, seed: int = 0) -> World:
    p = Path(path)
    text = p.read_text()
    data = tomllib.loads(text) if p.suffix == ".toml" else json.loads(text)
    try:
        cyl = tuple(Cylinder(float(c["x"]), float(c["y"]), float(c["radius"]),
                             float(c.get("height", TRUNK_HEIGHT_M)), c.get("texture", "bark"))
                    for c in data.get("cylinders", []))
        boxes = tuple(Box(float(b["x"]), float(b["y"]), float(b["size_x"]), float(b["size_y"]),
                          float(b.get("height", 3.0)), math.radians(float(b.get("yaw_deg", 0))),
                          b.get("texture", "brick"))
                      for b in data.get("boxes", []))
        start, goal = data["start"], data["goal"]
        world = World(name=data.get("name", p.stem), seed=seed,
                      start_xy_m=(float(start[0]), float(start[1])),
                      start_yaw_rad=math.radians(float(data.get("start_yaw_deg", 0.0))),
                      goal_xy_m=(float(goal[0]), float(goal[1])),
                      altitude_m=float(data.get("altitude", 2.0)), cylinders=cyl, boxes=boxes,
                      bounds_m=tuple(data.get("bounds", (-10, -10, 50, 10))))  # type: ignore
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise ValueError(f"world file {p}: {type(exc).__name__}: {exc} (see "
                         f"sim/worlds/example.toml)") from None
    return world


def build_world(name: str, seed: int = 0) -> World:
    """A built-in world by name, or a world file by path."""
    if name in BUILDERS:
        return BUILDERS[name](seed)
    if Path(name).suffix in (".toml", ".json") and Path(name).exists():
        return from_file(name, seed)
    raise ValueError(f"world {name!r}: not one of {', '.join(BUILDERS)} nor an existing "
                     f".toml/.json file")
