"""``foam evaluate``: success rates per (world, speed, planner) over seeded episodes.

Every planner runs in the same harness, with the full vehicle dynamics and the
body-mounted sensors, so every number is a side-by-side comparison. Episodes run in
lockstep with the cores in-process over ``--workers`` processes; results are
deterministic by seed, and an interrupted run resumes where it stopped (the episodes
are appended to ``episodes.jsonl`` as they finish).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import sys
import time
from pathlib import Path

import numpy as np

from foam_common.config import PLANNER_PRESETS, ConfigError, add_realism_arg, flag_overrides
from sim.evaluation import EpisodeError, Task, run_all
from sim.metrics import aggregate, markdown_table
from sim.worlds import BUILDERS

SAMPLE_TRAJECTORIES = 20


def parse_seeds(text: str) -> list[int]:
    """``100`` is seeds 0-99; ``9000-9099`` is that range, both ends included."""
    try:
        if "-" in text:
            a, b = (int(x) for x in text.split("-", 1))
            if b < a or a < 0:
                raise ValueError
            return list(range(a, b + 1))
        n = int(text)
        if n < 1:
            raise ValueError
        return list(range(n))
    except ValueError:
        raise ConfigError(f"--seeds {text!r}: a count (100) or a range (9000-9099)") from None


def parse_speeds(text: str) -> list[float]:
    try:
        speeds = [float(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise ConfigError(f"--speeds {text!r}: comma-separated speeds in m/s, e.g. "
                          f"4.5,7,10") from None
    if not speeds or any(not (0 < s <= 30) for s in speeds):
        raise ConfigError(f"--speeds {text!r}: each speed must be in (0, 30] m/s")
    return speeds


def parse_list(text: str, allowed: list[str], what: str) -> list[str]:
    items = [s.strip() for s in text.split(",") if s.strip()]
    bad = [s for s in items if s not in allowed and not (what == "world" and Path(s).exists())]
    if bad or not items:
        raise ConfigError(f"--{what}s: {', '.join(bad) or '(none)'} not among "
                          f"{', '.join(allowed)}")
    return items


def recordings_table(episodes: list[dict]) -> str:
    """The recorded episodes, linked, failures first: a failed seed opens in Foxglove."""
    rows = sorted((e for e in episodes if e.get("recording")),
                  key=lambda e: (e["outcome"] == "success", e["key"]))
    if not rows:
        return ""
    out = ["", "## Recordings", "", "| world | speed [m/s] | planner | seed | outcome | file |",
           "|---|---|---|---|---|---|"]
    out += [f"| {e['world']} | {e['speed_m_s']:g} | {e['planner']} | {e['seed']} | "
            f"{e['outcome']} | [{e['recording']}](recordings/{e['recording']}) |" for e in rows]
    return "\n".join(out) + "\n"


def _check_fleet(worlds: list[str], vehicles: int, transport: str, record: str | None
                 ) -> None:
    from sim.worlds import build_world, place_vehicles

    if transport != "inproc" or record:
        raise ConfigError("--vehicles: a fleet is evaluated in-process (--transport inproc), "
                          "without --record")
    for w in worlds:
        try:
            place_vehicles(build_world(w, 0), vehicles)
        except ValueError as exc:
            raise ConfigError(f"--vehicles {vehicles}: {exc}") from None


def add_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--world", "--worlds", dest="worlds", default="forest",
                   help=f"comma-separated: {', '.join(BUILDERS)} or world files")
    p.add_argument("--speeds", default="4.5", help="comma-separated [m/s]")
    p.add_argument("--seeds", default="10", help="a count (100) or a range (9000-9099)")
    p.add_argument("--planners", default="paper,foam",
                   help=f"comma-separated: {', '.join(PLANNER_PRESETS)}")
    p.add_argument("--transport", choices=["inproc", "zenoh"], default="inproc",
                   help="inproc: the cores in the evaluating processes; zenoh: the real "
                        "services as processes over an embedded router, per episode")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                   help="parallel episodes (with --executor ray and an address: the cluster's "
                        "CPUs instead)")
    p.add_argument("--executor", choices=["local", "ray"], default="local",
                   help="local: processes on this machine; ray: a local Ray instance, or the "
                        "Ray cluster at --address / RAY_ADDRESS (the cluster extra)")
    p.add_argument("--address", help="a Ray cluster's address, e.g. ray://head:10001 or auto")
    p.add_argument("--vehicles", type=int, default=1,
                   help="a fleet in each episode (crossing: 2-8), in-process; an episode "
                        "succeeds when every vehicle reaches its goal")
    p.add_argument("--camera", default=None, help="camera resolution, e.g. 320x240")
    add_realism_arg(p)
    p.add_argument("--fault", default="", metavar="KIND@Ts[,...]",
                   help="sensor faults in every episode: lidar-loss, camera-loss, "
                        "camera-freeze, lidar-zeros or lidar-max at a time, e.g. "
                        "lidar-loss@3s")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE")
    p.add_argument("--record", choices=["failures", "all"],
                   help="write an MCAP per failed (or every) episode to OUT/recordings/: open "
                        "it in Foxglove, or foam replay it")
    p.add_argument("--out", required=True, help="output folder (resumes if it exists)")


def run(args: argparse.Namespace) -> int:
    try:
        worlds = parse_list(args.worlds, list(BUILDERS), "world")
        planners = parse_list(args.planners, list(PLANNER_PRESETS), "planner")
        speeds = parse_speeds(args.speeds)
        seeds = parse_seeds(args.seeds)
        overrides = [*args.set, *flag_overrides(args, (("camera", "sim.camera_resolution"),
                                                       ("realism", "sim.realism"),
                                                       ("fault", "sim.faults")))]
        from foam_common.config import load_config

        load_config(overrides=[*overrides, f"sim.vehicles={args.vehicles}"],
                    env={})  # refuse a bad --set before running
        if args.vehicles > 1:
            _check_fleet(worlds, args.vehicles, args.transport, args.record)
    except ConfigError as exc:
        raise SystemExit(f"foam evaluate: {exc}") from None
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    record_dir = out / "recordings"
    if args.record:
        record_dir.mkdir(exist_ok=True)
    tasks = [Task(w, v, p, s, tuple(overrides), args.transport, args.record or "",
                  str(record_dir), args.vehicles) for w in worlds for v in speeds
             for p in planners for s in seeds]
    started = time.monotonic()
    ok = {"n": 0, "s": 0}

    def progress(r: dict, done: int, total: int) -> None:
        ok["n"] += 1
        ok["s"] += r["outcome"] == "success"
        rate = 100 * ok["s"] / ok["n"]
        elapsed = time.monotonic() - started
        eta = elapsed / ok["n"] * (total - done) if ok["n"] else 0
        bar = "#" * int(30 * done / total)
        sys.stdout.write(f"\r[{bar:<30}] {done}/{total} episodes, success so far {rate:.0f} %,"
                         f" ~{eta / 60:.0f} min left ")
        sys.stdout.flush()

    where = f"{args.workers} workers" if args.executor == "local" else \
        f"Ray ({args.address or os.environ.get('RAY_ADDRESS') or f'local, {args.workers} CPUs'})"
    print(f"foam evaluate: {len(tasks)} episodes ({len(worlds)} worlds x {len(speeds)} speeds x "
          f"{len(planners)} planners x {len(seeds)} seeds) on {where} -> {out}")
    try:
        episodes = run_all(tasks, out / "episodes.jsonl", args.workers, progress,
                           args.executor, args.address)
    except EpisodeError as exc:
        print()
        raise SystemExit(f"foam evaluate: an episode failed: {exc} (the episodes flown are "
                         f"kept in {out}; --log-level DEBUG shows where)") from None
    print()
    cells = aggregate(episodes)
    meta = {"command": shlex.join(["foam", *sys.argv[1:]]),
            "machine": f"{platform.machine()}, {os.cpu_count()} cores, "
                       f"{platform.python_implementation()} {platform.python_version()}",
            "executor": args.executor, "wall_time_s": round(time.monotonic() - started, 1)}
    (out / "results.json").write_text(json.dumps({"meta": meta, "cells": cells}, indent=1))
    (out / "results.md").write_text(markdown_table(cells) + recordings_table(episodes))
    pictures(episodes, cells, out)
    print(markdown_table(cells))
    print(f"results: {out / 'results.json'}, {out / 'results.md'}, pictures in {out}")
    return 0


def speed_ratio_picture(plt, cells: list[dict], path: Path, world: str) -> None:
    """Success against speed ratio, a point per (planner, speed): fast *and* safe is the
    top-right corner."""
    fig, ax = plt.subplots(figsize=(7, 4.5))
    markers = "osD^v<>pPX*h"
    for k, planner in enumerate(sorted({c["planner"] for c in cells})):
        cs = sorted((c for c in cells if c["planner"] == planner), key=lambda c: c["speed_m_s"])
        x = [c["mean_speed_ratio"] or 0.0 for c in cs]
        y = [100 * c["success_rate"] for c in cs]
        ax.plot(x, y, marker=markers[k % len(markers)], linestyle=":", label=planner)
        for c, xi, yi in zip(cs, x, y, strict=True):
            ax.annotate(f"{c['speed_m_s']:g}", (xi, yi), textcoords="offset points",
                        xytext=(4, 3), fontsize=7)
    ax.set_xlabel("speed ratio (straight distance / (time x commanded speed)), successes")
    ax.set_ylabel("success [%]")
    ax.set_xlim(0, 1.05)
    ax.set_ylim(-5, 105)
    ax.set_title(f"{world}: fast and safe is the top right (labels: commanded m/s)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def pictures(episodes: list[dict], cells: list[dict], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sim.plot import plot_trajectories
    from sim.worlds import build_world

    for world in sorted({c["world"] for c in cells}):
        fig, ax = plt.subplots(figsize=(7, 4.5))
        for planner in sorted({c["planner"] for c in cells if c["world"] == world}):
            cs = sorted((c for c in cells if c["world"] == world and c["planner"] == planner),
                        key=lambda c: c["speed_m_s"])
            v = [c["speed_m_s"] for c in cs]
            r = np.array([c["success_rate"] for c in cs])
            # clipped: at 0 % or 100 % the interval's rounding can put its end past the rate
            err = np.clip(np.array([[c["success_rate"] - c["ci_low"] for c in cs],
                                    [c["ci_high"] - c["success_rate"] for c in cs]]), 0, None)
            ax.errorbar(v, 100 * r, yerr=100 * err, marker="o", capsize=4, label=planner)
        ax.set_xlabel("speed [m/s]")
        ax.set_ylabel("success [%] (95 % Wilson interval)")
        ax.set_ylim(-5, 105)
        ax.set_title(f"{world}: success rate against speed")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        fig.savefig(out / f"success_{Path(world).stem}.png", dpi=110, bbox_inches="tight")
        plt.close(fig)
        speed_ratio_picture(plt, [c for c in cells if c["world"] == world],
                            out / f"fast_and_safe_{Path(world).stem}.png", world)
        for planner in sorted({c["planner"] for c in cells if c["world"] == world}):
            mine = [e for e in episodes if e["world"] == world and e["planner"] == planner]
            top = max(e["speed_m_s"] for e in mine)
            sample = sorted((e for e in mine if e["speed_m_s"] == top),
                            key=lambda e: e["seed"])[:SAMPLE_TRAJECTORIES]
            if not sample:
                continue
            runs = [(np.array(e["trajectory"]), e["outcome"] == "success", str(e["seed"]))
                    for e in sample]
            ok = sum(r[1] for r in runs)
            plot_trajectories(build_world(world, sample[0]["seed"]), runs,
                              out / f"map_{Path(world).stem}_{planner}.png",
                              f"{world}, {planner}, {top:g} m/s: {ok}/{len(runs)} succeed "
                              f"(map of seed {sample[0]['seed']}; failures red)")
