"""The sim service's side of the bus: what it publishes, what the services answer, and
the waits of the lockstep (sim/lockstep.py) on those answers."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import zenoh

from foam_common import messages as m
from foam_common.bus import Bus, query_status
from foam_common.keys import Keys, SimKeys
from foam_common.runtime import Counters
from sim import lockstep as lockstep_protocol
from sim.episode import Episode

GOAL_RETRIES = 100  # ticks of 50 ms for the planner to take the goal at the start
SERVICE_WAIT_S = 20.0  # at most this long for the services to come up before an episode
FIRST_ANSWER_S = 1.0  # tick 0: a sensor message unanswered this long is sent again

log = logging.getLogger("foam.sim")


class SimLink:
    """Publishers, the answers the services gave (guarded by ``cond``), the controls."""

    def __init__(self, bus: Bus, keys: Keys, lossless: bool, counters: Counters,
                 episodes: bool = True) -> None:
        """``episodes``: also the sim's own keys (clock, episodes, controls); a fleet's
        other vehicles' links have only their vehicle's."""
        self.bus, self.keys, self.counters = bus, keys, counters
        self.answers = a = lockstep_protocol.Answers()
        self.cond = threading.Condition()  # guards the answers; notified on each
        # lockstep is a promise of determinism: a sample dropped under load (a state the
        # camera then misses for derotation) would change the flight. Real time keeps
        # "newest wins", as the drivers do.
        self.image_out = bus.publisher(keys.image, lossless=lossless)
        self.scan_out = bus.publisher(keys.scan, lossless=lossless)
        self.state_out = bus.publisher(keys.state, lossless=lossless)
        self.goal_out = bus.publisher(keys.goal, lossless=True)  # once per episode
        self.tick_out = bus.publisher(keys.lockstep_tick, lossless=lossless)
        self.controls: list[m.EpisodeControl] = []
        if episodes:
            self.clock_out = bus.publisher(SimKeys.clock)
            # once per episode, and whoever runs episodes waits for it: never dropped
            self.result_out = bus.publisher(SimKeys.episode_result, lossless=True)
            self.started_out = bus.publisher(SimKeys.episode_started, lossless=True)
            self.world_out = bus.publisher(SimKeys.world, lossless=True)
            bus.subscribe(SimKeys.episode_control, m.EpisodeControl,
                          lambda c, t: self.controls.append(c))
        bus.subscribe(keys.camera_occupancy, m.SectorOccupancy,
                      lambda o, t: self.answer(camera_ns=max(a.camera_ns, o.stamp_ns)))
        bus.subscribe(keys.lidar_occupancy, m.SectorOccupancy,
                      lambda o, t: self.answer(lidar_ns=max(a.lidar_ns, o.stamp_ns)))
        bus.subscribe(keys.decision, m.PlannerDecision, lambda d, t: self.answer(decision=d))
        bus.subscribe(keys.command, m.VelocityCommand, lambda c, t: self.answer(command=c))

        def on_health(sample: zenoh.Sample) -> None:
            name = str(sample.key_expr).rsplit("/", 1)[-1]
            with self.cond:
                if sample.kind == zenoh.SampleKind.PUT:
                    a.alive.add(name)
                else:
                    a.alive.discard(name)
                self.cond.notify_all()

        self._liveliness = bus.session.liveliness().declare_subscriber(
            keys.health_all, on_health, history=True)

    def close(self) -> None:
        self._liveliness.undeclare()

    def answer(self, **kw) -> None:
        with self.cond:
            for k, v in kw.items():
                setattr(self.answers, k, v)
            self.cond.notify_all()

    def wait(self, pred: Callable[[], bool], timeout_s: float) -> bool:
        with self.cond:
            return self.cond.wait_for(pred, timeout_s)

    def send_goal(self, ep: Episode, started: m.EpisodeControl | None, stamp_ns: int) -> None:
        """The episode's goal, after saying which episode it is (a recorder draws its
        world); a fleet's other vehicles' links send only their goals (``started`` None)."""
        if started is not None:
            self.started_out.put(started)
            self.world_out.put(ep.world.geometry(stamp_ns, started.seq))
        self.goal_out.put(ep.goal())

    def sensors(self, ep: Episode) -> tuple[m.Image | None, m.LidarScan | None]:
        """Render and cast what is due at this tick, and publish it."""
        image, scan = ep.sensors()
        if image is not None:
            self.image_out.put(image)
        if scan is not None:
            self.scan_out.put(scan)
        return image, scan

    def wait_for_services(self, first: bool) -> bool:
        """Before the first tick: the planner must be up (perception is optional)."""
        a = self.answers
        ok = self.wait(lambda: "planner" in a.alive, SERVICE_WAIT_S)
        if not ok:
            log.warning("no planner after %.0f s; flying without one", SERVICE_WAIT_S)
        if first:  # a short grace for perception, at start only
            self.wait(lambda: {"camera", "lidar"} <= a.alive, 2.0)
        # A token seen means the router has the service's subscriptions (declared before
        # it, on the same link). What remains: our publishers must know a subscriber (else
        # a client drops its puts), and so must each service's.
        routes = {"camera": self.image_out, "lidar": self.scan_out, "planner": self.state_out}
        end = time.monotonic() + SERVICE_WAIT_S
        while time.monotonic() < end and not all(
                pub.has_subscribers for name, pub in routes.items() if name in a.alive):
            time.sleep(0.02)
        # ... and that the services' answers reach us (their puts are filtered the same way)
        while time.monotonic() < end:
            status = {s["service"]: s for s in query_status(self.bus.session, self.keys, 1.0)}
            if all(status.get(n, {}).get("outputs_matched") for n in routes if n in a.alive):
                break
            time.sleep(0.05)
        log.info("services alive: %s", ", ".join(sorted(a.alive)) or "none")
        return ok

    def await_perception(self, ep: Episode, image: m.Image | None, scan: m.LidarScan | None,
                         timeout: float) -> None:
        """Lockstep: every live perception service's answer to this tick, then the tick."""
        a = self.answers
        image_ns = image.stamp_ns if image is not None else None
        scan_ns = scan.stamp_ns if scan is not None else None

        def answered() -> bool:
            return lockstep_protocol.perception_answered(a, image_ns, scan_ns)

        if ep.tick == 0 and not self.wait(answered, FIRST_ANSWER_S):
            # the very first message can meet a route still forming: send it again
            # (logged: a service that had got it sees a repeated frame)
            log.warning("tick 0: no answer within %.1f s, sending again", FIRST_ANSWER_S)
            self.counters.add("resent")
            if image is not None and a.camera_ns < image.stamp_ns:
                self.image_out.put(image)
            if scan is not None and a.lidar_ns < scan.stamp_ns:
                self.scan_out.put(scan)
        if not self.wait(answered, timeout):
            self.counters.add("perception_timeouts")
            log.warning("tick %d: perception silent for %.1f s", ep.tick, timeout)
        with self.cond:
            tick_msg = lockstep_protocol.tick_message(a, ep.stamp_ns, ep.tick, timeout)
        self.tick_out.put(tick_msg)

    def exchange_state(self, ep: Episode, state: m.VehicleState, lockstep: bool,
                       timeout: float, sent: bool = False) -> m.VelocityCommand | None:
        """Publish the state (unless ``sent`` already: a fleet's states all go out before
        the sim waits for any); in lockstep, wait for the planner's answer to it."""
        a = self.answers
        t = state.stamp_ns
        for attempt in range(GOAL_RETRIES if ep.tick == 0 else 1):
            if attempt or not sent:
                self.state_out.put(state)
            if not lockstep or "planner" not in a.alive:
                break
            answered = self.wait(lambda: lockstep_protocol.decision_for(a, t) is not None,
                                 timeout if attempt == 0 else 0.05)
            if not answered:
                self.counters.add("planner_timeouts")
                log.warning("tick %d: no decision within %.1f s", ep.tick, timeout)
                break
            if a.decision is not None and a.decision.mode != "idle":
                break
            self.goal_out.put(ep.goal(attempt + 1))  # the planner missed the goal: again
        if lockstep:
            if not lockstep_protocol.command_expected(a, t):
                return None
            if not self.wait(lambda: lockstep_protocol.command_for(a, t) is not None, timeout):
                self.counters.add("commands_missed")
                log.warning("tick %d: decision without its command", ep.tick)
            return lockstep_protocol.command_for(a, t)
        cmd = a.command
        if cmd is None:
            return None
        return cmd if cmd.stamp_ns > (ep.last_command.stamp_ns if ep.last_command else -1) \
            else None
