"""Where the camera's obstacles beside a lidar are, against the sim's truth.

    .venv/bin/python benchmarks/camera_obstacles.py [--world forest,forest-limbs,glass]
        [--seeds 0-9] [--speed 4.5] [--planner foam] [--json FILE]

Flies episodes in-process in the ideal world and, at every camera frame, takes the
obstacle points that enter the planner's memory beside a lidar (those the lidar was blind
to: docs/algorithm.md, "What it remembers") and measures each against the truth: its
distance to the nearest obstacle surface at the flight altitude (trunks, boxes, limbs),
an obstacle within ``NEAR_M``, a phantom beyond ``FAR_M``. For a phantom it also reports
what the camera's pixel shows there (of the feature the point came from, the rendered
depth at its pixel): the ground, a surface at least ``BEYOND`` times as far as the feature
was ranged (the background past a silhouette), or one at about its range (the surface
itself, ranged short). Ideal world only: the rendered depth must be that of the frame the
camera core is processing.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from foam_cli.evaluate import parse_seeds
from foam_common.config import ConfigError, load_config, planner_preset
from foam_common.sectors import focal_px
from sim.episode import Episode
from sim.inproc import Pipeline
from sim.worlds import build_world

NEAR_M = 0.4  # a point this near an obstacle surface is that obstacle
FAR_M = 1.0  # ... this far from every surface, a phantom
BEYOND = 2.0  # a phantom's pixel shows a surface this many times farther: the background
GROUND_Z_M = 0.05  # the pixel's truth this low is the ground
MATCH_M = 0.5  # a remembered point and the camera feature it came from, at most this apart


def fly(world_name: str, seed: int, speed_m_s: float, planner: str) -> dict:
    cfg = load_config(overrides=[*planner_preset(planner), f"sim.world={world_name}",
                                 f"sim.speed_m_s={speed_m_s}", f"sim.world_seed={seed}"],
                      env={})
    world = build_world(world_name, seed)
    ep = Episode(world, cfg)
    pipe = Pipeline(cfg)
    pipe.begin(ep)
    camera = ep.camera
    truth: dict = {}
    if camera is not None and camera.ground is not None:  # the depth the frame was drawn with
        paint = camera.ground.paint

        def painting(gray: np.ndarray, depth_m: np.ndarray, eye: np.ndarray,
                     rot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            out = paint(gray, depth_m, eye, rot)
            truth.update(depth_m=out[1], eye=eye.copy(), rot=rot.copy())
            return out

        camera.ground.paint = painting
    memory = pipe.planner.window.memory
    remember = memory._remember
    counts: Counter = Counter()

    def remembering(occupancy) -> None:
        remember(occupancy)
        if occupancy.source != "camera" or not memory.lidar_profiles or not truth:
            return
        kept = next(p for p in memory.profiles if p.stamp_ns == occupancy.stamp_ns and
                    p.source == "camera").points_xy
        fd = pipe.camera.last_depth
        for xy in kept:
            clearance = world.clearance_m(float(xy[0]), float(xy[1]))
            counts["points"] += 1
            if clearance <= NEAR_M:
                counts["near"] += 1
            elif clearance > FAR_M:
                counts["phantom"] += 1
                counts[f"phantom_{what_the_pixel_shows(xy, fd, truth, camera)}"] += 1

    memory._remember = remembering
    try:
        while True:
            pipe.decide(ep)
            if ep.advance():
                break
        result = ep.result()
    finally:
        ep.close()
    return {"world": world_name, "seed": seed, "outcome": result.outcome,
            "speed_ratio": result.speed_ratio, **counts}


def what_the_pixel_shows(xy: np.ndarray, fd, truth: dict, camera) -> str:
    """The rendered truth at the pixel of the camera feature a phantom came from: the
    ground, the background well beyond it, or a surface at about its range."""
    if fd is None or not fd.obstacle.any():
        return "unmatched"
    eye, rot = truth["eye"], truth["rot"]
    obstacle = np.flatnonzero(fd.obstacle)
    point = fd.point_enu_m[obstacle]
    # where the planner was given each feature: ranged one sigma nearer, from the camera
    given = eye[:2] + (point[:, :2] - eye[:2]) * (1.0 - fd.rel_error[obstacle, None])
    gap = np.hypot(*(given - xy).T)
    if gap.min() > MATCH_M:
        return "unmatched"
    f = obstacle[int(np.argmin(gap))]
    u, v = np.round(fd.pixel_px[f]).astype(int)
    h, w = truth["depth_m"].shape
    if not (0 <= u < w and 0 <= v < h):
        return "unmatched"
    depth_m = float(truth["depth_m"][v, u])  # along the optical axis
    fwd, left, up = rot[:, 0], rot[:, 1], rot[:, 2]
    focal = focal_px(w, camera.hfov)
    ray = fwd - left * (u - (w - 1) / 2) / focal - up * (v - (h - 1) / 2) / focal
    if eye[2] + depth_m * ray[2] < GROUND_Z_M:
        return "ground"
    ranged_m = float((fd.point_enu_m[f] - eye) @ fwd)
    return "beyond" if depth_m >= BEYOND * ranged_m else "at_its_range"


KINDS = ("ground", "beyond", "at_its_range", "unmatched")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--world", default="forest,forest-limbs,glass")
    ap.add_argument("--seeds", default="0-9", help="a count (10) or a range (0-9)")
    ap.add_argument("--speed", type=float, default=4.5)
    ap.add_argument("--planner", default="foam")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", default="")
    a = ap.parse_args()
    worlds = a.world.split(",")
    try:
        seeds = parse_seeds(a.seeds)
        for w in worlds:
            build_world(w)
    except (ConfigError, ValueError) as exc:
        sys.exit(f"camera_obstacles.py: {exc}")
    tasks = [(w, s) for w in worlds for s in seeds]
    with ProcessPoolExecutor(a.workers) as pool:
        rows = list(pool.map(fly, [w for w, _ in tasks], [s for _, s in tasks],
                             [a.speed] * len(tasks), [a.planner] * len(tasks)))
    print("| world | episodes (successes) | points kept | at an obstacle | phantoms | "
          f"the phantom's pixel: the ground | the background (≥ {BEYOND:g}× as far) | "
          "a surface nearer than that | unmatched |")
    print("|---|---|---|---|---|---|---|---|---|")
    for w in worlds:
        rs = [r for r in rows if r["world"] == w]
        n = sum(r.get("points", 0) for r in rs)
        ph = sum(r.get("phantom", 0) for r in rs)
        share = [f"{sum(r.get(f'phantom_{k}', 0) for r in rs) / ph:.0%}" if ph else "–"
                 for k in KINDS]
        print(f"| `{w}` | {len(rs)} ({sum(r['outcome'] == 'success' for r in rs)}) | {n} | "
              f"{sum(r.get('near', 0) for r in rs) / max(n, 1):.0%} | {ph / max(n, 1):.0%} | "
              + " | ".join(share) + " |")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
