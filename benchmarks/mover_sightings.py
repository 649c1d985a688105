"""When could the sensors have seen the movers that came close?

    .venv/bin/python benchmarks/mover_sightings.py [--seeds 0-19] [--planner foam]
        [--realism vehicle] [--kind drone] [--json FILE]

Flies ``forest-movers`` episodes in-process and, for each mover of ``--kind`` that came
within ``CLOSE_M`` of the vehicle, reports from the sim's truth how long before the
closest approach (or the collision) it first stood

- inside the camera's field of view (its centre within the horizontal and vertical
  half-angles of the forward camera, ``CAMERA_RANGE_M`` at most), and
- across the lidar's scan plane (the tilted plane of the beams, at the mover's bearing and
  distance, passing within the mover's own height: a 2-D lidar pitched forward with the
  vehicle passes under a flat drone a few metres ahead), within the lidar's range,

and when the planner first followed it as a mover (a confirmed track within
``TRACKED_M`` of it): each over the ``APPROACH_S`` before the closest approach, with the
range then and the share of the last ``BEFORE_S`` it held; and the mover's bearing from
the nose a second before the closest approach. Occlusion by trunks is not counted:
these are the best any detector on these sensors could do.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from foam_cli.evaluate import parse_seeds
from foam_common.config import ConfigError, load_config, planner_preset
from sim.episode import Episode
from sim.inproc import Pipeline
from sim.scene import DRONE_HEIGHT_M
from sim.worlds import build_world

CLOSE_M = 2.0  # centre to centre: a mover that came this close is reported
CAMERA_RANGE_M = 15.0
TRACKED_M = 1.0
BEFORE_S = 1.0
APPROACH_S = 3.0


def fly(seed: int, planner: str, realism: str, kind: str) -> list[dict]:
    cfg = load_config(overrides=[*planner_preset(planner), "sim.world=forest-movers",
                                 "sim.speed_m_s=4.5", f"sim.world_seed={seed}",
                                 f"sim.realism={realism}"], env={})
    world = build_world("forest-movers", seed)
    ep = Episode(world, cfg)
    pipe = Pipeline(cfg)
    pipe.begin(ep)
    hfov, vfov = ep.camera.hfov, ep.camera.vfov
    movers = [(i, m) for i, m in enumerate(world.movers) if m.kind == kind]
    samples: dict[int, list[tuple]] = {i: [] for i, _ in movers}
    try:
        while True:
            pipe.decide(ep)
            t_s = ep.time_ns / 1e9
            q = ep.quad
            truth, est = ep.truth(), ep.state()
            # the memory's frame is the estimate's: its tracks, moved into the truth
            mem = pipe.planner.window.memory
            to_truth = np.array(truth.position_enu_m[:2]) - \
                mem.poses.to_memory(est.position_enu_m[:2])
            tracks = [tr.at(ep.stamp_ns) + to_truth for tr in mem.movers.moving
                      if not tr.known]
            for i, m in movers:
                mx, my, mz = m.position(t_s)
                rel = np.array([mx, my, mz]) - q.pos
                dist = float(np.hypot(rel[0], rel[1]))
                body = q.R.T @ rel  # the mover in the vehicle's own axes (FLU)
                bearing = math.atan2(body[1], body[0])
                elevation = math.atan2(body[2], math.hypot(body[0], body[1]))
                in_camera = body[0] > 0 and abs(bearing) <= hfov / 2 and \
                    abs(elevation) <= vfov / 2 and dist <= CAMERA_RANGE_M
                # the scan plane (the body's xy plane, lifted by the mount) at the mover's
                # place: its height there against the mover's own extent
                plane = q.pos + q.R @ np.array([0.0, 0.0, ep.lidar.height_m])
                normal = q.R[:, 2]
                z_plane = plane[2] - float(normal[:2] @ (np.array([mx, my]) - plane[:2])) / \
                    normal[2]
                half = DRONE_HEIGHT_M / 2 if m.kind == "drone" else m.height_m / 2
                in_plane = abs(z_plane - mz) <= half and dist <= ep.lidar.range_m
                tracked = any(float(np.hypot(*(c - np.array([mx, my])))) <= TRACKED_M
                              for c in tracks)
                samples[i].append((t_s, dist, math.degrees(bearing), in_camera, in_plane,
                                   tracked))
            if ep.advance():
                break
        result = ep.result()
    finally:
        ep.close()
    out = []
    for i, m in movers:
        s = samples[i]
        closest = min(range(len(s)), key=lambda k: s[k][1])
        t_close, d_close = s[closest][0], s[closest][1]
        if d_close > CLOSE_M:
            continue
        hit = result.outcome == "mover-collision" and result.collided_with.startswith(
            f"mover {i} ")

        before = min(range(len(s)), key=lambda k: abs(s[k][0] - (t_close - BEFORE_S)))
        out.append({"seed": seed, "planner": planner, "mover": i, "kind": m.kind,
                    "collided": hit, "closest_m": round(d_close, 2),
                    "in_camera": seen_from(s, closest, 3),
                    "in_lidar_plane": seen_from(s, closest, 4),
                    "tracked": seen_from(s, closest, 5),
                    "bearing_deg_1s_before": round(s[before][2], 1)})
    return out


def seen_from(s: list[tuple], closest: int, col: int) -> dict | None:
    """Over the ``APPROACH_S`` before the closest approach: how long before it ``s[k][col]``
    first held and from how far, and its share of the last ``BEFORE_S``."""
    t_close = s[closest][0]
    window = [j for j in range(closest + 1) if t_close - s[j][0] <= APPROACH_S]
    held = [j for j in window if s[j][col]]
    if not held:
        return None
    last = [j for j in window if t_close - s[j][0] <= BEFORE_S]
    return {"before_s": round(t_close - s[held[0]][0], 2), "range_m": round(s[held[0]][1], 2),
            "share_last_s": round(sum(bool(s[j][col]) for j in last) / len(last), 2)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="0-19", help="a count (20) or a range (0-19)")
    ap.add_argument("--planner", default="foam")
    ap.add_argument("--realism", default="vehicle", choices=("ideal", "vehicle"))
    ap.add_argument("--kind", default="drone", choices=("drone", "walker"))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", default="")
    a = ap.parse_args()
    try:
        seeds = parse_seeds(a.seeds)
    except ConfigError as exc:
        sys.exit(f"mover_sightings.py: {exc}")
    with ProcessPoolExecutor(a.workers) as pool:
        rows = [r for rs in pool.map(fly, seeds, [a.planner] * len(seeds),
                                     [a.realism] * len(seeds), [a.kind] * len(seeds))
                for r in rs]

    def cell(x: dict | None) -> str:
        return "never" if x is None else \
            f"{x['before_s']:.2f} s, {x['range_m']:.1f} m ({x['share_last_s']:.0%})"

    print("| seed | collided | closest [m] | in the camera's view | across the lidar's plane "
          "| tracked as a mover | bearing 1 s before |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['seed']} | {'yes' if r['collided'] else 'no'} | {r['closest_m']:.2f} | "
              f"{cell(r['in_camera'])} | {cell(r['in_lidar_plane'])} | {cell(r['tracked'])} "
              f"| {r['bearing_deg_1s_before']:+.0f}° |")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
