"""Which camera obstacles the planner's hold would keep, per lidar-blind margin.

    python benchmarks/hold_points.py --world forest-dense --seeds 1000-1004 --camera 320x240 \
        [--set camera.lk_predict=false ...]

Flies `foam` episodes in-process (sim.inproc) and, for every camera obstacle point the
planner asks the lidar about, records its range, how far the lidar saw free past it and
what it truly lies on (the world's geometry: a trunk, or a pane / limb). Prints, per margin,
how many points of each kind would pass the hold's lidar-blind test
(``planner.camera_obstacle_hold_lidar_past_m``). docs/results.md, "Session 13".
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from sim.episode import Episode
from sim.evaluation import Task, sensors_used
from sim.inproc import Pipeline
from sim.worlds import _box_distance, build_world

MARGINS_M = (1.0, 1.5, 2.0, 2.5, 3.0)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--world", default="forest-dense")
    p.add_argument("--seeds", default="1000-1004", help="first-last")
    p.add_argument("--camera", default="320x240")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a config override, as for foam evaluate")
    args = p.parse_args()
    first, last = map(int, args.seeds.split("-"))
    overrides = (f"sim.camera_resolution={args.camera}", *args.set)
    rows = []  # (past_m: lidar free past the point, on_blind_kind)
    for seed in range(first, last + 1):
        # the episode `foam evaluate --planners foam --speeds 4.5` flies
        cfg = Task(args.world, 4.5, "foam", seed, overrides).config()
        world = build_world(args.world, seed)
        cam, lid = sensors_used(cfg)
        pipe = Pipeline(cfg)
        planner = pipe.planner.fast
        ask = planner._lidar_free_past

        def recording(pts: np.ndarray, world=world, ask=ask) -> np.ndarray | None:
            past = ask(pts)
            if past is None:
                return past
            for (x, y), m in zip(pts, past, strict=True):
                trunk = min((math.hypot(c.x_m - x, c.y_m - y) - c.radius_m
                             for c in world.cylinders), default=math.inf)
                other = min([_box_distance(b, x, y) for b in world.boxes] +
                            [limb.distance_m(x, y, limb.z_m) for limb in world.limbs],
                            default=math.inf)
                if np.isfinite(m):  # within the test's range
                    rows.append((float(m), other < trunk))
            return past

        planner._lidar_free_past = recording
        episode = Episode(world, cfg.sim, camera=cam, lidar=lid, hfov_deg=cfg.sectors.hfov_deg)
        try:
            result = pipe.run(episode)
        finally:
            episode.close()
        print(f"seed {seed}: {result.outcome} {result.time_s:.1f} s")
    past = np.array([r[0] for r in rows])
    blind_kind = np.array([r[1] for r in rows], bool)
    print(f"{len(rows)} points within range: {int((~blind_kind).sum())} on trunks, "
          f"{int(blind_kind.sum())} on panes or limbs")
    for margin in MARGINS_M:
        held = past >= margin
        print(f"margin {margin:.1f} m: trunk points held {int((held & ~blind_kind).sum())}, "
              f"pane/limb points held {int((held & blind_kind).sum())}")


if __name__ == "__main__":
    main()
