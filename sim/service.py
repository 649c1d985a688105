"""foam-sim: the simulator as a service, on the very keys the real drivers use.

It publishes the camera image, the lidar scan and the vehicle state, and flies the
VelocityCommand it receives. In lockstep (the default) each control tick follows
sim/lockstep.py: sensors out, every live perception service's answer in, a LockstepTick
and the state out, the planner's decision (and its command) for that tick in, then the
physics. Deterministic for a seed and as fast as the machine allows: the same trajectory
as the in-process pipeline, bit for bit. A service that does not answer within
``sim.lockstep_timeout_s`` is logged and skipped; one whose liveliness token is gone is
not waited for, so a dead service cannot hang the sim. In real-time mode the sim paces
itself to the wall clock and waits for nobody.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

from foam_common import messages as m
from foam_common.config import FoamConfig
from foam_common.keys import Keys, vehicle_ids
from foam_common.runtime import NS_PER_S, now_ns
from foam_common.service import Service, service_main
from sim.episode import Episode
from sim.fleet import Fleet
from sim.link import SimLink
from sim.worlds import build_world, place_vehicles

IDLE_WAIT_S = 0.1


class SimService(Service):
    """The pybullet simulator: vehicle, camera, lidar, worlds, episodes."""

    name = "sim"

    @classmethod
    def preflight(cls, cfg: FoamConfig) -> None:
        sim = cfg.sim
        try:
            place_vehicles(build_world(sim.world, sim.world_seed), sim.vehicles)
        except ValueError as exc:
            raise SystemExit(f"foam-sim: {exc}") from None
        if sim.vehicles > 1 and sim.autopilot != "none":
            raise SystemExit("foam-sim: a fleet (sim.vehicles > 1) flies the command keys: "
                             "sim.autopilot must be none")

    def setup(self) -> None:
        sim = self.cfg.sim
        lossless = sim.lockstep and sim.autopilot == "none"
        self.vids = vehicle_ids(sim.vehicles, self.cfg.vehicle_id)
        self.link = SimLink(self.bus, Keys(self.vids[0]), lossless, self.counters)
        # a fleet's other vehicles: their own keys on the same session
        self.links = [self.link] + [SimLink(self.bus, Keys(v), lossless, self.counters,
                                            episodes=False) for v in self.vids[1:]]
        self.fleet: Fleet | None = None
        self.loop = None
        if sim.autopilot != "none":
            from sim.mavlink_loop import MavlinkLoop

            if sim.lockstep:
                self.log.info("with a MAVLink autopilot the sim runs in real time")
            self.loop = MavlinkLoop(sim, self.link, self.counters, self.mode)
            self.log.info("MAVLink autopilot (%s) on %s", sim.autopilot, sim.mavlink)
        self.episode: Episode | None = None
        self.episodes_done = 0
        args = self.args
        self.max_episodes = getattr(args, "episodes", 1) if args else 1
        self.exit_after = bool(getattr(args, "exit_after", False)) if args else False
        self.start_episode(sim.world, sim.world_seed, sim.speed_m_s)

    # ------------------------------------------------------------ episodes

    def start_episode(self, world_name: str, seed: int, speed: float) -> None:
        if self.episode is not None:
            if self.loop is not None:  # the autopilot's clock runs on across episodes
                self.loop.base_s = self.loop.now_s(self.episode)
                self.loop.finished_wall = None
            self.close_episode()
        world = build_world(world_name, seed)
        if len(self.vids) > 1:
            cfgs = [replace(self.cfg, vehicle_id=v,
                            sim=replace(self.cfg.sim, speed_m_s=speed)) for v in self.vids]
            self.fleet = Fleet(world, cfgs)
            self.episode = self.fleet.episodes[0]
        else:
            self.episode = Episode(world, self.cfg, speed_m_s=speed)
        self.log.info("episode: world %s seed %d, %.1f m/s, renderer %s", world.name, seed,
                      speed, self.episode.scene.renderer_name)
        self._goal_sent = False
        self._wall0 = time.monotonic()
        if self.loop is not None:
            self.loop.begin()
        self._started = m.EpisodeControl(now_ns(), self.episodes_done + 1, "reset", world_name,
                                         seed, speed, world.altitude_m)
        self.mode.set("waiting", "for the services")

    def _send_goal(self, ep: Episode) -> None:
        self.link.send_goal(ep, self._started, now_ns())

    def _handle_controls(self) -> None:
        controls = self.link.controls
        while controls:
            c = controls.pop(0)
            if c.command == "stop" and self.episode is not None:
                for ep in self.fleet.episodes if self.fleet is not None else [self.episode]:
                    ep.stop()
                self._finish()
            elif c.command == "reset":
                self.start_episode(c.world, c.world_seed, c.speed_m_s)

    # ------------------------------------------------------------ the tick

    def tick(self) -> None:
        self._handle_controls()
        ep = self.episode
        if ep is None or (self.fleet.over if self.fleet is not None else ep.outcome):
            if self.loop is not None and ep is not None:
                self.loop.idle(ep)
            self.shutdown.wait(IDLE_WAIT_S)
            return
        if self.loop is not None:
            if self.loop.tick(ep, self._send_goal, self._clock, self.shutdown):
                self._finish()
            return
        if self.fleet is not None:
            self._tick_fleet(self.fleet)
            return
        link, lockstep = self.link, self.cfg.sim.lockstep
        if not self._goal_sent:
            link.wait_for_services(first=not self.episodes_done)
            self._goal_sent = True
            self._send_goal(ep)
            self.mode.set("flying")
        timeout = self.cfg.sim.lockstep_timeout_s
        image, scan = link.sensors(ep)
        t_wall = time.perf_counter()  # latency: from the sensor data out to the command in
        if lockstep:
            link.await_perception(ep, image, scan, timeout)
        state = ep.state()
        command = link.exchange_state(ep, state, lockstep, timeout)
        latency_ms = (time.perf_counter() - t_wall) * 1e3
        ep.apply(command, latency_ms if command is not None else None)
        self._clock(ep)
        if ep.advance():
            self._finish()
        elif not lockstep:  # real time: pace to the wall clock
            ahead = ep.time_ns / NS_PER_S - (time.monotonic() - self._wall0)
            if ahead > 0:
                self.shutdown.wait(ahead)

    def _tick_fleet(self, fleet: Fleet) -> None:
        """One tick of every vehicle still flying: all sensors out, every perception's
        answer, all states out, every planner's answer; then the fleet's physics."""
        lockstep, timeout = self.cfg.sim.lockstep, self.cfg.sim.lockstep_timeout_s
        pairs = list(zip(self.links, fleet.episodes, strict=True))
        if not self._goal_sent:
            for k, (link, ep) in enumerate(pairs):
                link.wait_for_services(first=not self.episodes_done)
                link.send_goal(ep, self._started if k == 0 else None, now_ns())
            self._goal_sent = True
            self.mode.set("flying")
        flying = [(link, ep) for link, ep in pairs if not ep.outcome]
        t_wall = time.perf_counter()
        sent = [(link, ep, *link.sensors(ep)) for link, ep in flying]
        if lockstep:
            for link, ep, image, scan in sent:
                link.await_perception(ep, image, scan, timeout)
        states = [(link, ep, ep.state()) for link, ep in flying]
        for link, _, state in states:
            link.state_out.put(state)
        for link, ep, state in states:
            command = link.exchange_state(ep, state, lockstep, timeout, sent=True)
            ep.apply(command, None if command is None else
                     (time.perf_counter() - t_wall) * 1e3)
        over = fleet.advance()
        latest = fleet.latest  # the fleet's clock: the episodes still flying
        self._clock(latest)
        if over:
            self._finish()
        elif not lockstep:
            ahead = latest.time_ns / NS_PER_S - (time.monotonic() - self._wall0)
            if ahead > 0:
                self.shutdown.wait(ahead)

    def close_episode(self) -> None:
        if self.fleet is not None:
            self.fleet.close()
        elif self.episode is not None:
            self.episode.close()

    def _clock(self, ep: Episode) -> None:
        wall0 = self.loop.wall0 if self.loop is not None else self._wall0
        self.link.clock_out.put(m.SimClock(ep.time_ns, ep.tick, ep.tick,
                                           _rtf(ep.time_ns, wall0)))

    def _finish(self) -> None:
        ep = self.episode
        assert ep is not None
        if self.fleet is not None:
            self._finish_fleet(self.fleet)
            return
        result = ep.result()
        self.link.result_out.put(result)
        if self.loop is not None:
            self.loop.finished_wall = time.monotonic()
        self.episodes_done += 1
        rtf = _rtf(ep.time_ns, self.loop.wall0 if self.loop is not None else self._wall0)
        self.log.info("episode over: %s in %.1f s (path ratio %.2f, min clearance %.2f m, "
                      "real-time factor %.2f)%s", result.outcome, result.time_s,
                      result.path_ratio, result.min_clearance_m, rtf,
                      f", hit {result.collided_with}" if result.collided_with else "")
        self.mode.set(result.outcome)
        out = getattr(self.args, "result_json", None) if self.args else None
        if out:
            record = {"result": dict(result.__dict__),
                      "trajectory": [[s.t_s, s.x_m, s.y_m, s.z_m, s.speed_m_s, s.yaw_rad]
                                     for s in ep.trace.samples],
                      "world": ep.world.name, "world_seed": ep.world.seed,
                      "real_time_factor": rtf}
            Path(out).parent.mkdir(parents=True, exist_ok=True)
            Path(out).write_text(json.dumps(record, default=str))
        if self.exit_after and self.episodes_done >= self.max_episodes:
            self.exit_code = 0 if result.outcome == "success" else 1
            self.shutdown.set()

    def _finish_fleet(self, fleet: Fleet) -> None:
        """Each vehicle's result on the result key, in vehicle order, then the fleet's."""
        for r in fleet.results():
            self.link.result_out.put(r)
        self.episodes_done += 1
        summary = fleet.summary()
        rows = summary["vehicles"]
        for vid, r in zip(self.vids, rows, strict=True):
            self.log.info("episode over for %s: %s in %.1f s (min clearance %.2f m)%s", vid,
                          r["outcome"], r["time_s"], r["min_clearance_m"],
                          f", hit {r['collided_with']}" if r["collided_with"] else "")
        self.mode.set(summary["outcome"])
        out = getattr(self.args, "result_json", None) if self.args else None
        if out:
            record = {"result": {k: v for k, v in summary.items() if k != "vehicles"},
                      "vehicles": [{"vehicle_id": vid, "result": row, "trajectory": [
                          [s.t_s, s.x_m, s.y_m, s.z_m, s.speed_m_s, s.yaw_rad]
                          for s in ep.trace.samples]}
                          for vid, row, ep in zip(self.vids, rows, fleet.episodes,
                                                  strict=True)],
                      "world": fleet.episodes[0].world.name,
                      "world_seed": fleet.episodes[0].world.seed,
                      "real_time_factor": _rtf(fleet.latest.time_ns, self._wall0)}
            record["trajectory"] = record["vehicles"][0]["trajectory"]
            Path(out).parent.mkdir(parents=True, exist_ok=True)
            Path(out).write_text(json.dumps(record, default=str))
        if self.exit_after and self.episodes_done >= self.max_episodes:
            self.exit_code = 0 if summary["outcome"] == "success" else 1
            self.shutdown.set()

    def close(self) -> None:
        if self.loop is not None:
            self.loop.close()
        for link in self.links:
            link.close()
        self.close_episode()

    def run(self) -> int:
        self.exit_code = 0
        super().run()
        return self.exit_code


def _rtf(sim_ns: int, wall0: float) -> float:
    wall = time.monotonic() - wall0
    return min(sim_ns / NS_PER_S / wall, 1e6) if wall > 0 else 0.0


def add_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--world", help="pole | forest | forest-dense | bugtrap | town | crossing "
                   "| FILE")
    p.add_argument("--seed", type=int, help="world seed")
    p.add_argument("--speed", type=float, help="mission speed [m/s]")
    p.add_argument("--vehicles", type=int, help="a fleet: uav1 ... uavN, each its own goal "
                   "(world crossing)")
    p.add_argument("--realtime", action="store_true", help="pace to the wall clock")
    p.add_argument("--exit-after", action="store_true",
                   help="exit after the episode(s): status 0 on success")
    p.add_argument("--episodes", type=int, default=1, help="with --exit-after")
    p.add_argument("--result-json", metavar="PATH", help="write the result and trajectory")
    p.add_argument("--autopilot", choices=["px4", "ardupilot"],
                   help="play a MAVLink autopilot for foam-mavlink (real time)")
    p.add_argument("--mavlink", metavar="CONNECTION",
                   help="its endpoint (default udpout:127.0.0.1:14550)")
    p.add_argument("--start-landed", action="store_true",
                   help="with --autopilot: start disarmed on the ground (foam-mavlink --arm)")


FLAGS = (("world", "sim.world"), ("seed", "sim.world_seed"), ("speed", "sim.speed_m_s"),
         ("vehicles", "sim.vehicles"),
         ("realtime", "sim.lockstep=false"), ("autopilot", "sim.lockstep=false"),
         ("autopilot", "sim.autopilot"), ("mavlink", "sim.mavlink"),
         ("start_landed", "sim.start_landed"))


def main(argv: list[str] | None = None) -> int:
    return service_main(SimService, add_args, FLAGS, argv)


if __name__ == "__main__":
    raise SystemExit(main())

