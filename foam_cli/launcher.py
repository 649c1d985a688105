"""``foam up`` and ``foam demo``: the embedded router plus every service as its own process.

The launcher *is* the Zenoh router (a Python session in router mode), so nothing else
has to be installed or started. It starts each service by its console script, exactly
as a user would on a Jetson, and never imports them. Ctrl-C or SIGTERM stops them all
(SIGTERM, then SIGKILL after a grace period); a child that dies is reported, and
restarted with ``--restart``.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from foam_common import messages as m
from foam_common.bus import DEFAULT_ENDPOINT, Bus, free_endpoint, open_session, router_config
from foam_common.config import (
    ConfigError,
    add_realism_arg,
    flag_overrides,
    load_config,
    planner_preset,
)
from foam_common.keys import Keys, SimKeys, vehicle_ids
from foam_common.manifests import MANIFESTS, console_script
from foam_common.runtime import Shutdown

log = logging.getLogger("foam.up")
SERVICES = tuple(MANIFESTS)
DEFAULT_SERVICES = ("camera", "lidar", "planner", "sim")
GROUND_SERVICES = ("camera", "lidar")  # perception a ground station may run for a vehicle
SIM_MAVLINK_PORT = 14550
STOP_GRACE_S = 5.0
RESTART_DELAY_S = 1.0


@dataclass
class Child:
    name: str
    argv: list[str]
    env: dict[str, str]
    log_path: Path | None
    proc: subprocess.Popen | None = None
    restarts: int = 0
    exit_codes: list[int] = field(default_factory=list)

    def start(self) -> None:
        out = open(self.log_path, "ab") if self.log_path else None  # noqa: SIM115
        self.proc = subprocess.Popen(self.argv, env=self.env, stdout=out or None,
                                     stderr=subprocess.STDOUT if out else None,
                                     start_new_session=True)
        log.info("started %s (pid %d)%s", self.name, self.proc.pid,
                 f", log {self.log_path}" if self.log_path else "")


# paced by the wall clock (real time, or an autopilot over MAVLink), the planner decides as
# soon as perception answers; in lockstep it decides on the state, as in-process
LAUNCH_FLAGS = (("world", "sim.world"), ("speed", "sim.speed_m_s"), ("seed", "sim.world_seed"),
                ("realism", "sim.realism"), ("vehicles", "sim.vehicles"),
                ("realtime", "planner.decide_on=any"), ("autopilot", "planner.decide_on=any"),
                ("realtime", "planner.in_flight_commands=true"),
                ("autopilot", "planner.in_flight_commands=true"),
                ("realtime", "sim.lockstep=false"))


class Launcher:
    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.shutdown = Shutdown()
        self.children: list[Child] = []
        self.endpoint = getattr(args, "router", None) or args.listen or DEFAULT_ENDPOINT
        self.run_dir = Path(args.run_dir) if args.run_dir else None
        self.overrides = [*planner_preset(args.planner), *(args.set or []),
                          *flag_overrides(args, LAUNCH_FLAGS)]
        # refuse a bad configuration here, before any process starts
        self.cfg = load_config(args.config, self.overrides)
        self.services = [s.strip() for s in args.services.split(",") if s.strip()]
        if self.cfg.sim.vehicles > 1 and "sim" in self.services:
            from sim.worlds import build_world, place_vehicles  # numpy only, no pybullet

            try:
                place_vehicles(build_world(self.cfg.sim.world, self.cfg.sim.world_seed),
                               self.cfg.sim.vehicles)
            except ValueError as exc:
                raise ConfigError(f"--vehicles {self.cfg.sim.vehicles}: {exc}") from None
        self.autopilot = getattr(args, "autopilot", None)
        if self.autopilot and "mavlink" not in self.services:
            self.services.append("mavlink")  # the bridge in the loop, as on the vehicle
        self.record_args = ([] if not getattr(args, "record", None) else ["--out", args.record]) \
            + (["--view"] if getattr(args, "view", False) else [])
        if self.record_args and "record" not in self.services:
            self.services.insert(0, "record")  # first: it must hear the episode's start
        # perception off-board: a router per vehicle joined to this one (the ground
        # station's), each vehicle's other services on its own router
        self.ground = [s.strip() for s in (getattr(args, "ground_services", "") or "")
                       .split(",") if s.strip()] if getattr(args, "perception", "onboard") \
            == "ground" else []
        if set(self.ground) - set(GROUND_SERVICES):
            raise ConfigError(f"--ground-services: {','.join(self.ground)}: of "
                              f"{','.join(GROUND_SERVICES)}")
        self.vehicle_routers: dict[str, str] = {}
        unknown = set(self.services) - set(SERVICES)
        if unknown:
            raise ConfigError(f"--services: {', '.join(sorted(unknown))} not among "
                              f"{', '.join(SERVICES)}")

    def child_env(self, vehicle_id: str | None = None, endpoint: str | None = None
                  ) -> dict[str, str]:
        env = dict(os.environ)
        env.update({"FOAM_ZENOH_MODE": "client", "FOAM_ZENOH_CONNECT": endpoint or self.endpoint,
                    "FOAM_VEHICLE_ID": vehicle_id or self.cfg.vehicle_id,
                    "PYTHONUNBUFFERED": "1"})
        env.pop("FOAM_ZENOH_LISTEN", None)
        return env

    def spawn_all(self) -> None:
        sets = [a for o in self.overrides for a in ("--set", o)]
        if self.args.config:
            sets += ["--config", self.args.config]
        vids = vehicle_ids(self.cfg.sim.vehicles, self.cfg.vehicle_id)
        if self.ground:
            for vid in vids:
                self._spawn_router(vid)
        for name in self.services:
            # a fleet: each vehicle's own services; one sim flies them all
            for vid in vids if name not in ("sim", "record") else vids[:1]:
                self._spawn(name, sets, vid if len(vids) > 1 else None)

    def _spawn_router(self, vid: str) -> None:
        """The vehicle's own router, joined to the ground station's (this one)."""
        endpoint = free_endpoint()
        argv = [*console_script("router"), "--listen", endpoint, "--connect", self.endpoint]
        log_path = self.run_dir / f"router-{vid}.log" if self.run_dir else None
        child = Child(f"router-{vid}", argv, self.child_env(), log_path)
        child.start()
        self.children.append(child)
        self.vehicle_routers[vid] = endpoint

    def _spawn(self, name: str, sets: list[str], vid: str | None) -> None:
        argv = console_script(name) + sets
        if self.autopilot and name == "sim":
            via = getattr(self.args, "mavlink_via", None) or f"127.0.0.1:{SIM_MAVLINK_PORT}"
            argv += ["--autopilot", self.autopilot, "--mavlink", f"udpout:{via}"]
        if self.autopilot and name == "mavlink":
            argv += ["--connection", f"udpin:127.0.0.1:{SIM_MAVLINK_PORT}"]
        if name == "record":
            argv += self.record_args
        if name == "sim" and self.args.exit_after:
            argv += ["--exit-after"]
            if self.run_dir:
                argv += ["--result-json", str(self.run_dir / "result.json")]
        label = f"{name}-{vid}" if vid and name not in ("sim", "record") else name
        log_path = self.run_dir / f"{label}.log" if self.run_dir else None
        # on the vehicle's router unless the ground station runs it (or it is the sim)
        onboard = name not in (*self.ground, "sim", "record")
        endpoint = self.vehicle_routers.get(vid or self.cfg.vehicle_id) if onboard else None
        child = Child(label, argv, self.child_env(vid, endpoint), log_path)
        child.start()
        self.children.append(child)
        if name == "record":
            self._wait_live(name, child)

    def _wait_live(self, name: str, child: Child, timeout_s: float = 20.0) -> None:
        """Until the service's liveliness token shows (or it dies): the recorder is up
        before the sim starts the episode."""
        from foam_common.bus import live_services
        from foam_common.config import ZenohConfig

        session = open_session(ZenohConfig(mode="client", connect=(self.endpoint,)))
        try:
            end = time.monotonic() + timeout_s
            while time.monotonic() < end and child.proc and child.proc.poll() is None:
                if name in live_services(session, Keys(self.cfg.vehicle_id), 0.5):
                    return
            log.warning("%s not live after %.0f s; starting the others anyway", name, timeout_s)
        finally:
            session.close()

    def watch(self) -> int:
        """Until Ctrl-C, or the sim exits with --exit-after: its status is ours."""
        while not self.shutdown.requested:
            for c in self.children:
                code = c.proc.poll() if c.proc else None
                if code is None:
                    continue
                c.exit_codes.append(code)
                if c.name == "sim" and self.args.exit_after:
                    return code
                log.error("%s exited with status %d", c.name, code)
                if self.args.restart:
                    time.sleep(RESTART_DELAY_S)
                    c.restarts += 1
                    c.start()
                else:
                    c.proc = None
            self.shutdown.wait(0.2)
        return 0

    def stop_all(self) -> None:
        live = [c for c in self.children if c.proc and c.proc.poll() is None]
        for c in live:
            c.proc.send_signal(signal.SIGTERM)  # type: ignore[union-attr]
        end = time.monotonic() + STOP_GRACE_S
        for c in live:
            try:
                c.proc.wait(max(0.1, end - time.monotonic()))  # type: ignore[union-attr]
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop within %.0f s: killing it", c.name, STOP_GRACE_S)
                c.proc.kill()  # type: ignore[union-attr]
                c.proc.wait()  # type: ignore[union-attr]
        log.info("all services stopped")


class Progress:
    """Prints the flight as it goes: position, speed, planner mode, once a second."""

    def __init__(self, bus: Bus, vids: list[str]) -> None:
        self.lock = threading.Lock()
        self.fleet = len(vids) > 1
        self.decisions: dict[str, m.PlannerDecision] = {}
        self.result: m.EpisodeResult | None = None
        self._last_print: dict[str, float] = {}
        for vid in vids:
            keys = Keys(vid)
            bus.subscribe(keys.state, m.VehicleState,
                          lambda s, t, vid=vid: self._on_state(vid, s))
            bus.subscribe(keys.decision, m.PlannerDecision,
                          lambda d, t, vid=vid: self.decisions.__setitem__(vid, d))
        bus.subscribe(SimKeys.episode_result, m.EpisodeResult,
                      lambda r, t: setattr(self, "result", r))

    def _on_state(self, vid: str, s: m.VehicleState) -> None:
        t = s.stamp_ns / 1e9
        if t - self._last_print.get(vid, -1.0) >= 1.0:
            self._last_print[vid] = t
            d = self.decisions.get(vid)
            v = (s.velocity_enu_m_s[0] ** 2 + s.velocity_enu_m_s[1] ** 2) ** 0.5
            who = f"{vid}  " if self.fleet else ""
            print(f"  {who}t={t:5.1f} s  x={s.position_enu_m[0]:6.1f}  "
                  f"y={s.position_enu_m[1]:6.1f}  speed={v:4.1f} m/s  planner: "
                  f"{d.mode if d else '-':<8} {d.sensors if d else ''}", flush=True)


def add_up_args(p: argparse.ArgumentParser, demo: bool = False) -> None:
    p.add_argument("--world", help="pole | forest | forest-dense | bugtrap | town | crossing | "
                   "FILE" + (" (default forest; crossing for a fleet)" if demo else ""))
    p.add_argument("--speed", type=float, default=4.5 if demo else None, help="[m/s]")
    p.add_argument("--seed", type=int, default=None, help="world seed")
    p.add_argument("--vehicles", type=int, default=None,
                   help="a fleet: uav1 ... uavN, each with its own camera, lidar and planner "
                        "(world crossing)")
    add_realism_arg(p)
    p.add_argument("--planner", default="foam", help="foam | paper | lidar-only | ...")
    p.add_argument("--services", default=",".join(DEFAULT_SERVICES),
                   help=f"which to start, of {','.join(SERVICES)} (default "
                        f"{','.join(DEFAULT_SERVICES)})")
    p.add_argument("--autopilot", choices=["px4", "ardupilot"],
                   help="the sim plays this autopilot over MAVLink, foam-mavlink in the loop "
                        "(real time)")
    p.add_argument("--perception", choices=("onboard", "ground"), default="onboard",
                   help="ground: each vehicle gets its own router joined to the embedded one "
                        "(the ground station's), where --ground-services run for every "
                        "vehicle; the planner (and bridge) on the vehicle's router")
    p.add_argument("--ground-services", default="camera",
                   help=f"with --perception ground: of {','.join(GROUND_SERVICES)}")
    p.add_argument("--listen", help=f"the embedded router's endpoint (default {DEFAULT_ENDPOINT})")
    p.add_argument("--router", metavar="ENDPOINT",
                   help="use the router running there (foam-router) instead of embedding one")
    p.add_argument("--mavlink-via", metavar="HOST:PORT",
                   help="with --autopilot: the sim's autopilot sends there instead of to the "
                        f"bridge's port {SIM_MAVLINK_PORT} (a relay: a radio link's loss and "
                        "delay)")
    p.add_argument("--restart", action="store_true", help="restart a service that dies")
    p.add_argument("--realtime", action="store_true", help="the sim paces to the wall clock")
    p.add_argument("--config", help="TOML configuration for every service")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE")
    p.add_argument("--run-dir", help="write logs and results here")
    p.add_argument("--exit-after", action="store_true", default=demo,
                   help="stop everything when the sim's episode ends")
    p.add_argument("--record", metavar="FILE.mcap",
                   help="record the flight (foam-record; open it in Foxglove, or foam replay)")
    p.add_argument("--view", action="store_true",
                   help="serve the live Foxglove view on ws://127.0.0.1:8765 (foam-record)")
    p.add_argument("--log-level", default="INFO")


def add_demo_args(p: argparse.ArgumentParser) -> None:
    add_up_args(p, demo=True)


def _start(args: argparse.Namespace) -> tuple[Launcher, object]:
    try:
        launcher = Launcher(args)
    except ConfigError as exc:
        raise SystemExit(f"configuration error: {exc}") from None
    if launcher.run_dir:
        launcher.run_dir.mkdir(parents=True, exist_ok=True)
    if getattr(args, "router", None):
        from foam_common.config import ZenohConfig

        session = open_session(ZenohConfig(mode="client", connect=(launcher.endpoint,)))
        log.info("using the Zenoh router at %s", launcher.endpoint)
        return launcher, session
    router = open_session(router_config([launcher.endpoint]))
    log.info("embedded Zenoh router listening on %s", launcher.endpoint)
    return launcher, router


def _run(launcher: Launcher, session: object) -> int:
    """Spawn, watch until done, stop every child, close the router's session."""
    try:
        launcher.spawn_all()
        return launcher.watch()
    finally:
        launcher.stop_all()
        session.close()  # type: ignore[attr-defined]


def run_up(args: argparse.Namespace) -> int:
    return _run(*_start(args))


def run_demo(args: argparse.Namespace) -> int:
    if args.world is None:  # a fleet flies the world with a place for each vehicle
        args.world = "crossing" if (args.vehicles or 1) > 1 else "forest"
    stamp = time.strftime("%Y%m%d-%H%M%S")
    args.run_dir = args.run_dir or f"runs/demo-{stamp}"
    args.exit_after = True
    launcher, router = _start(args)
    cfg = launcher.cfg
    print(f"FOAM demo: {cfg.sim.world} world (seed {cfg.sim.world_seed}) at "
          f"{cfg.sim.speed_m_s} m/s, planner {args.planner}; services "
          f"{', '.join(launcher.services)} as processes over Zenoh ({launcher.endpoint}); "
          f"logs in {launcher.run_dir}", flush=True)
    watcher = Bus(router, Keys(cfg.vehicle_id), "demo")  # type: ignore[arg-type]
    progress = Progress(watcher, vehicle_ids(cfg.sim.vehicles, cfg.vehicle_id))
    return _report(launcher, progress, _run(launcher, watcher))  # closing it closes the router


def _report(launcher: Launcher, progress: Progress, code: int) -> int:
    run_dir = launcher.run_dir
    assert run_dir is not None
    result_path = run_dir / "result.json"
    if not result_path.exists():
        print(f"FOAM demo: no episode result (exit status {code}); see the logs in {run_dir}")
        return code or 1
    record = json.loads(result_path.read_text())
    r = record["result"]
    if "vehicles" in record:
        return _report_fleet(launcher, record)
    import numpy as np

    from sim.plot import plot_episode  # only now: matplotlib and the worlds
    from sim.worlds import build_world

    traj = np.array(record["trajectory"])
    world = build_world(launcher.cfg.sim.world, launcher.cfg.sim.world_seed)
    coll = r.get("collision_position_enu_m")
    png = plot_episode(world, traj[:, 1:3], traj[:, 4], run_dir / "trajectory.png",
                       f"{world.name} seed {world.seed}: {r['outcome']} in "
                       f"{float(r['time_s']):.1f} s", coll if isinstance(coll, list) else None)
    summary = {"world": world.name, "seed": world.seed, "speed_m_s": launcher.cfg.sim.speed_m_s,
               "planner": launcher.args.planner, **r,
               "real_time_factor": record.get("real_time_factor"),
               "trajectory_png": str(png)}
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    print(f"FOAM demo: {r['outcome'].upper()} in {float(r['time_s']):.1f} s, path "
          f"{float(r['path_length_m']):.1f} m (ratio {float(r['path_ratio']):.2f}), min "
          f"clearance {float(r['min_clearance_m']):.2f} m, command latency p50 "
          f"{float(r['command_latency_ms_p50']):.1f} ms"
          f"{', hit ' + r['collided_with'] if r.get('collided_with') else ''}")
    print(f"FOAM demo: picture {png}, summary {run_dir / 'summary.json'}")
    return 0 if r["outcome"] == "success" else 1


def _report_fleet(launcher: Launcher, record: dict) -> int:
    run_dir = launcher.run_dir
    assert run_dir is not None
    import numpy as np

    from sim.plot import plot_fleet
    from sim.worlds import build_world, place_vehicles

    cfg = launcher.cfg
    world = build_world(cfg.sim.world, cfg.sim.world_seed)
    runs = [(np.array(v["trajectory"])[:, 1:3], v["result"]["outcome"] == "success",
             v["vehicle_id"]) for v in record["vehicles"]]
    r = record["result"]
    png = plot_fleet(place_vehicles(world, len(runs)), runs, run_dir / "trajectory.png",
                     f"{world.name} seed {world.seed}, {len(runs)} vehicles: {r['outcome']}")
    summary = {"world": world.name, "seed": world.seed, "speed_m_s": cfg.sim.speed_m_s,
               "planner": launcher.args.planner, **r,
               "vehicles": [{"vehicle_id": v["vehicle_id"], **v["result"]}
                            for v in record["vehicles"]],
               "real_time_factor": record.get("real_time_factor"), "trajectory_png": str(png)}
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    for v in record["vehicles"]:
        vr = v["result"]
        hit = f", hit {vr['collided_with']}" if vr.get("collided_with") else ""
        print(f"FOAM demo: {v['vehicle_id']} {vr['outcome'].upper()} in "
              f"{float(vr['time_s']):.1f} s{hit}")
    sep = r.get("min_separation_m")
    print(f"FOAM demo: fleet {r['outcome'].upper()}, {r['vehicles_arrived']} of {len(runs)} "
          f"at their goals, closest two vehicles came "
          f"{'–' if sep is None else format(float(sep), '.2f')} m apart")
    print(f"FOAM demo: picture {png}, summary {run_dir / 'summary.json'}")
    return 0 if r["outcome"] == "success" else 1
