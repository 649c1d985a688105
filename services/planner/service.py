"""foam-planner: occupancies + state + goal in; VelocityCommand and PlannerDecision out.

It decides once per new vehicle state, with ``now`` = the state's stamp, so it runs
on whatever clock the state runs on (wall clock on a vehicle, sim time in lockstep); with
``planner.decide_on = any`` also on each new occupancy, with the newest state and ``now``
= the newer of the two stamps, so a frame's decision does not wait for the next state.
When states stop arriving, the watchdog decides anyway with ``now`` advanced by the
wall time since the last one: the core then sees a stale state and stops.
"""

from __future__ import annotations

import threading
import time

from foam_common import messages as m
from foam_common.bus import Latest
from foam_common.keys import SimKeys, gives_way, vehicle_of
from foam_common.runtime import NS_PER_S, Transitions
from foam_common.service import Service, service_main
from services.planner.core import PlannerCore

WATCHDOG_S = 0.05  # decide at least this often while a goal is active


class PlannerService(Service):
    """Fusion (eq. 3) and local planning."""

    name = "planner"

    def setup(self) -> None:
        c = self.cfg
        self.core = PlannerCore(c.planner, c.sectors.count, c.sectors.hfov_rad)
        self.wake = threading.Event()  # a state, or (decide_on = any) an occupancy arrived
        on_occupancy = self.wake if c.planner.decide_on == "any" else None
        self.camera: Latest[m.SectorOccupancy] = self.bus.latest(
            self.keys.camera_occupancy, m.SectorOccupancy, on_occupancy)
        self.lidar: Latest[m.SectorOccupancy] = self.bus.latest(
            self.keys.lidar_occupancy, m.SectorOccupancy, on_occupancy)
        self.state: Latest[m.VehicleState] = self.bus.latest(self.keys.state, m.VehicleState,
                                                             self.wake)
        self.goals: Latest[m.Goal] = self.bus.latest(self.keys.goal, m.Goal)
        # the other vehicles' states (planner.traffic), taken in the decision's thread
        self.traffic: dict[str, m.VehicleState] = {}
        self._traffic_lock = threading.Lock()
        if c.planner.traffic and c.planner.mode == "foam":
            # the vehicle's own state is on the same expression: skipped undecoded
            self.bus.subscribe_each(self.keys.traffic, m.VehicleState, self._on_traffic,
                                    lambda key: vehicle_of(key) != self.keys.vid)
        # the sim in lockstep names the occupancies each state's decision must see
        self.lockstep: Latest[m.LockstepTick] = self.bus.latest(self.keys.lockstep_tick,
                                                                m.LockstepTick)
        # the oracle reads the sim's world instead of the sensors
        self.world: Latest[m.WorldGeometry] | None = self.bus.latest(
            SimKeys.world, m.WorldGeometry) if c.planner.mode == "oracle" else None
        self._world_version = 0
        self.command_out = self.bus.publisher(self.keys.command)
        self.decision_out = self.bus.publisher(self.keys.decision)
        self.sensors = Transitions(self.log, "none")
        self._state_version = 0
        self._occupancy_versions = (0, 0)
        self._goal_version = 0
        self.mode.set("idle")

    def _on_traffic(self, key: str, state: m.VehicleState, _t: int) -> None:
        with self._traffic_lock:
            self.traffic[vehicle_of(key)] = state

    def _take_traffic(self) -> None:
        with self._traffic_lock:
            traffic, self.traffic = self.traffic, {}
        for vid, state in traffic.items():
            self.core.note_traffic(vid, state, gives_way(self.keys.vid, vid))

    def tick(self) -> None:
        self.wake.wait(WATCHDOG_S)
        self.wake.clear()  # before take(): a sample arriving now sets it again
        if self.world is not None:
            world, wv = self.world.take()
            if world is not None and wv != self._world_version:
                self._world_version = wv
                self.core.set_world(world)
        goal, gv = self.goals.take()
        if goal is not None and gv != self._goal_version:
            self._goal_version = gv
            self.core.set_goal(goal, self.state.get())
            self.log.info("goal (%.1f, %.1f) at %.1f m, %.1f m/s", *goal.position_enu_m[:2],
                          goal.position_enu_m[2], goal.speed_m_s)
        state, sv = self.state.take()
        if state is None:
            return
        if sv != self._state_version:
            self._await_lockstep(state)
        (camera, cv), (lidar, lv) = self.camera.take(), self.lidar.take()
        fresh_occupancy = self.cfg.planner.decide_on == "any" and \
            (cv, lv) != self._occupancy_versions and self.core.goal is not None
        self._occupancy_versions = (cv, lv)
        newest = max([state.stamp_ns, *(o.stamp_ns for o in (camera, lidar) if o is not None)])
        if sv != self._state_version:
            self._state_version = sv
            now = newest if fresh_occupancy else state.stamp_ns
        elif fresh_occupancy:
            now = newest  # the newer clock of the state and the occupancy
        elif self.core.goal is not None:
            waited_ns = int(self.state.age_s * NS_PER_S)
            if waited_ns < self.cfg.planner.state_timeout_s * NS_PER_S:
                return
            now = state.stamp_ns + waited_ns  # the state is stale by now: failsafe
        else:
            return
        self._take_traffic()
        out = self.core.step(now, state, camera, lidar)
        d = out.decision
        self.mode.set(d.mode, d.reason)
        self.sensors.set(d.sensors, d.reason)
        if out.command is not None:
            self.command_out.put(out.command)
        self.decision_out.put(d)

    def _await_lockstep(self, state: m.VehicleState) -> None:
        """In lockstep, the occupancies the sim held before this state, whichever way they
        came (the camera's and the sim's samples travel separately)."""
        tick = self.lockstep.get()
        if tick is None or tick.stamp_ns != state.stamp_ns:
            return  # a vehicle, or the sim in real time
        if tick.satisfied_by(self.camera.get(), self.lidar.get()):
            return
        self.counters.add("lockstep_waits")  # the state overtook an occupancy
        end = time.monotonic() + tick.wait_s
        while not tick.satisfied_by(self.camera.get(), self.lidar.get()):
            if time.monotonic() > end or self.shutdown.requested:
                self.counters.add("lockstep_timeouts")
                self.log.warning("tick %d: occupancies older than the sim's after %.1f s",
                                 tick.seq, tick.wait_s)
                return
            time.sleep(0.0005)


def main(argv: list[str] | None = None) -> int:
    return service_main(PlannerService, None, (), argv)


if __name__ == "__main__":
    raise SystemExit(main())
