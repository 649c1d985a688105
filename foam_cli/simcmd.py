"""``foam sim``: one episode, against the running services or with the cores in-process."""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from foam_common.bus import add_session_args, config_from_args, exit_on_config_error
from foam_common.config import add_realism_arg, flag_overrides, planner_preset


def add_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--world", default="pole", help="pole | forest | forest-dense | bugtrap | "
                                                   "town | FILE")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--speed", type=float, default=None, help="[m/s]")
    p.add_argument("--vehicles", type=int, default=None,
                   help="a fleet: uav1 ... uavN (world crossing), each against its own "
                        "services (FOAM_VEHICLE_ID), or all in-process with --inproc")
    add_realism_arg(p)
    p.add_argument("--plot", metavar="OUT.png", help="write the top-down picture here")
    p.add_argument("--inproc", action="store_true",
                   help="run the cores in this process (no services, no Zenoh)")
    p.add_argument("--planner", default=None, help="with --inproc: foam | paper | ...")
    p.add_argument("--record", metavar="FILE.mcap", help="record the episode (MCAP)")
    p.add_argument("--view", action="store_true",
                   help="serve the live Foxglove view (record.port, 8765) while it flies")
    add_session_args(p)


def run(args: argparse.Namespace) -> int:
    extra = flag_overrides(args, (("world", "sim.world"), ("seed", "sim.world_seed"),
                                  ("speed", "sim.speed_m_s"), ("realism", "sim.realism"),
                                  ("vehicles", "sim.vehicles")))
    if args.planner:
        extra += list(planner_preset(args.planner))
    cfg = exit_on_config_error(lambda: config_from_args(args, extra))
    if cfg.sim.vehicles > 1:
        return _run_fleet(args, cfg)
    if args.inproc:
        from sim.episode import Episode
        from sim.inproc import Pipeline
        from sim.worlds import build_world

        ep = Episode(build_world(cfg.sim.world, cfg.sim.world_seed), cfg)
        rec = None
        if args.record or args.view:

            from services.recorder.view import EpisodeRecording

            rec = EpisodeRecording(args.record or "", cfg.vehicle_id,
                                   cfg.sectors.hfov_rad, cfg.record.jpeg_quality,
                                   cfg.record.chunk_kb, cfg.record.port if args.view else 0)
        try:
            result = Pipeline(cfg).run(ep, tap=rec.tap if rec else None)
            traj = np.array([[s.t_s, s.x_m, s.y_m, s.z_m, s.speed_m_s, s.yaw_rad]
                             for s in ep.trace.samples])
        finally:
            ep.close()
            if rec is not None:
                rec.close()
        r = result.__dict__
    else:
        from sim.service import SimService

        out = Path(tempfile.mkdtemp(prefix="foam-sim-")) / "result.json"
        args.exit_after, args.episodes, args.result_json = True, 1, str(out)
        recorder = _start_recorder(args) if args.record or args.view else None
        try:
            SimService(cfg, args).run()
        finally:
            if recorder is not None:
                recorder.terminate()
                recorder.wait(15)
        if not out.exists():
            raise SystemExit("foam sim: the episode did not finish")
        record = json.loads(out.read_text())
        r, traj = record["result"], np.array(record["trajectory"])
    print(f"{cfg.sim.world} seed {cfg.sim.world_seed}: {r['outcome']} in "
          f"{float(r['time_s']):.1f} s, path ratio {float(r['path_ratio']):.2f}, min clearance "
          f"{float(r['min_clearance_m']):.2f} m"
          f"{', hit ' + r['collided_with'] if r.get('collided_with') else ''}")
    if args.plot:
        from sim.plot import plot_episode
        from sim.worlds import build_world

        coll = r.get("collision_position_enu_m")
        plot_episode(build_world(cfg.sim.world, cfg.sim.world_seed), traj[:, 1:3], traj[:, 4],
                     args.plot, f"{cfg.sim.world} seed {cfg.sim.world_seed}: {r['outcome']}",
                     list(coll) if coll else None)
        print(f"picture: {args.plot}")
    return 0 if r["outcome"] == "success" else 1


def _start_recorder(args: argparse.Namespace):
    """foam-record beside the episode, on the same bus, until it ends."""
    import subprocess
    import time

    from foam_common.manifests import console_script

    argv = console_script("record") + (["--out", args.record] if args.record else []) + \
        (["--view"] if args.view else [])
    for endpoint in args.connect or ():
        argv += ["--connect", endpoint]
    for flag in ("config", "vehicle_id", "mode"):
        if getattr(args, flag):
            argv += [f"--{flag.replace('_', '-')}", getattr(args, flag)]
    for override in args.set:
        argv += ["--set", override]
    proc = subprocess.Popen(argv)
    time.sleep(2.0)  # it must hear the episode start (the sim waits for its services too)
    return proc


def _run_fleet(args: argparse.Namespace, cfg) -> int:
    """A fleet's episode: in-process, or against each vehicle's running services."""
    from dataclasses import replace

    from foam_common.keys import vehicle_ids
    from sim.worlds import build_world, place_vehicles

    world = build_world(cfg.sim.world, cfg.sim.world_seed)
    try:
        place_vehicles(world, cfg.sim.vehicles)
    except ValueError as exc:
        raise SystemExit(f"foam sim: {exc}") from None
    if args.record or args.view:
        raise SystemExit("foam sim: a fleet is not recorded (--record, --view): record "
                         "each vehicle with foam-record --vehicle-id")
    vids = vehicle_ids(cfg.sim.vehicles, cfg.vehicle_id)
    if args.inproc:
        from sim.fleet import Fleet
        from sim.inproc import Pipeline, run_fleet

        cfgs = [replace(cfg, vehicle_id=v) for v in vids]
        fleet = Fleet(world, cfgs)
        try:
            run_fleet(fleet, [Pipeline(c) for c in cfgs])
            tracks = [np.array([[s.x_m, s.y_m] for s in ep.trace.samples])
                      for ep in fleet.episodes]
            summary = fleet.summary()
        finally:
            fleet.close()
        rows = list(zip(vids, summary["vehicles"], strict=True))
    else:
        from sim.service import SimService

        out = Path(tempfile.mkdtemp(prefix="foam-sim-")) / "result.json"
        args.exit_after, args.episodes, args.result_json = True, 1, str(out)
        SimService(cfg, args).run()
        if not out.exists():
            raise SystemExit("foam sim: the episode did not finish")
        record = json.loads(out.read_text())
        summary = record["result"]
        rows = [(v["vehicle_id"], v["result"]) for v in record["vehicles"]]
        tracks = [np.array(v["trajectory"])[:, 1:3] for v in record["vehicles"]]
    for vid, r in rows:
        hit = f", hit {r['collided_with']}" if r.get("collided_with") else ""
        print(f"{vid}: {r['outcome']} in {float(r['time_s']):.1f} s, path ratio "
              f"{float(r['path_ratio']):.2f}{hit}")
    sep = summary.get("min_separation_m")
    print(f"{cfg.sim.world} seed {cfg.sim.world_seed}, {len(rows)} vehicles: "
          f"{summary['outcome']}, closest two {'–' if sep is None else f'{sep:.2f}'} m apart")
    if args.plot:
        from sim.plot import plot_fleet

        plot_fleet(place_vehicles(world, len(rows)),
                   [(t, r["outcome"] == "success", v) for t, (v, r) in
                    zip(tracks, rows, strict=True)],
                   args.plot, f"{world.name} seed {world.seed}: {summary['outcome']}")
        print(f"picture: {args.plot}")
    return 0 if summary["outcome"] == "success" else 1
