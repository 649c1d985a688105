"""A fleet where one vehicle's planner is gone: does anyone fly into it?

    python benchmarks/fleet_lost_planner.py [--vehicles 2] [--lost uav2] [--seeds 100-119]
        [--planner foam] [--json PATH]

Flies the ``crossing`` in-process (the sim's fleet, as ``foam evaluate --vehicles N``
does) and, in each seed, stops the ``--lost`` vehicle's planner part of the way in
(2.5, 3.0, 3.5, 4.0 or 4.5 s after the start, by seed): from then on that vehicle gets no
command, flies on with its last for the autopilot's setpoint timeout and then holds where
it is, as over the services when its planner process dies. With two vehicles the lost
one holds on the other's line. Reports per seed the fleet's outcome (``timeout``: the
lost vehicle never arrives, the others did; a ``vehicle-collision`` is what this
measures) and the closest two vehicles came. ``PYTHONPATH=<another checkout>`` flies that
checkout's planner and sim instead (``git worktree add /tmp/before <commit>``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

# appended, not first: PYTHONPATH=<another checkout> flies that checkout's code
sys.path.append(str(Path(__file__).resolve().parents[1]))

from foam_cli.evaluate import parse_seeds
from foam_common.config import ConfigError, FoamConfig, load_config, planner_preset
from foam_common.keys import vehicle_ids
from sim.episode import Episode
from sim.evaluation import sensors_used
from sim.fleet import Fleet
from sim.inproc import Pipeline, run_fleet
from sim.worlds import build_world

T_MAX_S = 20.0  # the others arrive in about 12 s


class LostPlanner(Pipeline):
    """A pipeline whose planner stops at ``stop_s``: the vehicle still senses and
    reports its state, and gets no command."""

    def __init__(self, cfg: FoamConfig, stop_s: float) -> None:
        super().__init__(cfg)
        self.stop_s = stop_s

    def decide(self, episode: Episode) -> None:
        if episode.stamp_ns / 1e9 < self.stop_s:
            super().decide(episode)
            return
        episode.sensors()
        episode.apply(None)


def stop_s_of(seed: int) -> float:
    return 2.5 + 0.5 * (seed % 5)


def fly(vehicles: int, lost: str, seed: int, planner: str) -> dict:
    cfgs = [load_config(overrides=[*planner_preset(planner), f"vehicle_id={v}",
                                   f"sim.t_max_s={T_MAX_S}"], env={})
            for v in vehicle_ids(vehicles)]
    camera, lidar = sensors_used(cfgs[0])
    fleet = Fleet(build_world("crossing", seed), cfgs, camera=camera, lidar=lidar)
    try:
        run_fleet(fleet, [LostPlanner(c, stop_s_of(seed)) if c.vehicle_id == lost
                          else Pipeline(c) for c in cfgs])
        s = fleet.summary()
    finally:
        fleet.close()
    return {"seed": seed, "stop_s": stop_s_of(seed), "outcome": s["outcome"],
            "outcomes": [v["outcome"] for v in s["vehicles"]],
            "min_separation_m": s["min_separation_m"]}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--vehicles", type=int, default=2)
    p.add_argument("--lost", default="uav2", help="the vehicle whose planner stops")
    p.add_argument("--seeds", default="100-119", help="crossing seeds, e.g. 0-9")
    p.add_argument("--planner", default="foam", help="the planner preset every vehicle flies")
    p.add_argument("--json")
    args = p.parse_args(argv)
    if args.lost not in vehicle_ids(args.vehicles):
        raise SystemExit(f"fleet_lost_planner.py: --lost {args.lost} is not one of "
                         f"{', '.join(vehicle_ids(args.vehicles))}")
    try:
        seeds = parse_seeds(args.seeds)
    except ConfigError as exc:
        raise SystemExit(f"fleet_lost_planner.py: {exc}") from None
    rows = []
    for seed in seeds:
        rows.append(fly(args.vehicles, args.lost, seed, args.planner))
        print(json.dumps(rows[-1]), flush=True)
    hits = sum(r["outcome"] == "vehicle-collision" for r in rows)
    others_arrived = sum(all(o == "success" for v, o in zip(vehicle_ids(args.vehicles),
                                                             r["outcomes"], strict=True)
                             if v != args.lost) for r in rows)
    summary = {"vehicles": args.vehicles, "lost": args.lost, "planner": args.planner,
               "seeds": args.seeds, "episodes": len(rows), "vehicle_collisions": hits,
               "others_arrived": others_arrived,
               "min_separation_m": min(r["min_separation_m"] for r in rows)}
    print(json.dumps(summary))
    if args.json:
        Path(args.json).write_text(json.dumps({"summary": summary, "episodes": rows},
                                              indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
