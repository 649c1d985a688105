"""The cores wired in one process with the sim: no Zenoh, for fast batch evaluation.

It runs the very node functions the services run (``perceive_image``,
``perceive_scan``, ``PlannerCore.step``) in the tick order the sim's lockstep
imposes on the services, so in lockstep both give the same trajectory.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from typing import Any

from foam_common.config import FoamConfig
from foam_common.frames import STATES_HELD, StepFilter
from foam_common.keys import Keys, SimKeys, gives_way
from foam_common.messages import EpisodeControl, EpisodeResult, SectorOccupancy
from services.camera.core import CameraCore, perceive_image
from services.lidar.core import LidarCore, perceive_scan
from services.planner.core import PlannerCore
from sim.episode import Episode
from sim.fleet import Fleet


class Pipeline:
    """Camera, lidar and planner cores, fed tick by tick."""

    def __init__(self, cfg: FoamConfig) -> None:
        self.camera = CameraCore(cfg.camera, cfg.sectors)
        self.lidar = LidarCore(cfg.lidar, cfg.sectors)
        self.planner = PlannerCore(cfg.planner, cfg.sectors.count, cfg.sectors.hfov_rad)
        self.camera_occ: SectorOccupancy | None = None
        self.lidar_occ: SectorOccupancy | None = None
        self.decisions: list = []
        self.keys = Keys(cfg.vehicle_id)

    def run(self, episode: Episode, keep_decisions: bool = False,
            tap: Callable[[str, Any], None] | None = None) -> EpisodeResult:
        """``tap(key, message)`` sees every message the services would have put on the bus,
        in the order they would have (``foam evaluate --record``)."""
        self.begin(episode, keep_decisions, tap)
        while True:
            self.decide(episode)
            if episode.advance():
                return self.finish(episode)

    def begin(self, episode: Episode, keep_decisions: bool = False,
              tap: Callable[[str, Any], None] | None = None) -> None:
        """The episode's start, its world and goal, as the sim announces them."""
        self._tap, self._keep = tap, keep_decisions
        # at tick 0 perception has no state yet, exactly as the services have none
        self._states: deque = deque(maxlen=STATES_HELD)  # what the sensor nodes hold
        self._steps = StepFilter()
        w, k = episode.world, self.keys
        self._put(SimKeys.episode_started, EpisodeControl(0, 1, "reset", w.name, w.seed,
                                                          episode.speed_m_s, w.altitude_m))
        geometry = w.geometry()
        self._put(SimKeys.world, geometry)
        self.planner.set_world(geometry)
        goal = episode.goal()
        self._put(k.goal, goal)
        self.planner.set_goal(goal, None)

    def _put(self, key: str, msg: Any) -> None:
        if self._tap is not None and msg is not None:
            self._tap(key, msg)

    def decide(self, episode: Episode) -> None:
        """One tick up to the physics: sense, perceive, plan, and apply the command."""
        k, put, states = self.keys, self._put, self._states
        t0 = time.perf_counter()
        image, scan = episode.sensors()
        put(k.image, image)
        put(k.scan, scan)
        if image is not None:
            # a frozen frame gives nothing: the last occupancy goes stale
            occ = perceive_image(self.camera, image, tuple(states))
            put(k.camera_occupancy, occ)
            self.camera_occ = occ or self.camera_occ
        if scan is not None:
            self.lidar_occ = perceive_scan(self.lidar, scan, tuple(states))
            put(k.lidar_occupancy, self.lidar_occ)
        state = episode.state()
        put(k.state, state)
        out = self.planner.step(state.stamp_ns, state, self.camera_occ, self.lidar_occ)
        put(k.command, out.command)
        put(k.decision, out.decision)
        if self._keep:
            self.decisions.append(out.decision)
        episode.apply(out.command, (time.perf_counter() - t0) * 1e3)
        states.append(self._steps.filter(state))  # as the perception services hold them

    def finish(self, episode: Episode) -> EpisodeResult:
        result = episode.result()
        self._put(SimKeys.episode_result, result)
        return result


def run_fleet(fleet: Fleet, pipelines: list[Pipeline]) -> list[EpisodeResult]:
    """Every vehicle's pipeline, tick by tick, on the fleet's one clock."""
    for p, ep in zip(pipelines, fleet.episodes, strict=True):
        p.begin(ep)
    while True:
        # every planner hears the others' states of this tick before it decides, as over
        # the bus, where the sim publishes every vehicle's state before it waits for any
        states = [(vid, ep.state()) for vid, ep in zip(fleet.vids, fleet.episodes,
                                                       strict=True) if not ep.outcome]
        for p, ep in zip(pipelines, fleet.episodes, strict=True):
            if not ep.outcome:
                for vid, s in states:
                    if vid != p.keys.vid:
                        p.planner.note_traffic(vid, s, gives_way(p.keys.vid, vid))
                p.decide(ep)
        if fleet.advance():
            return [p.finish(ep) for p, ep in zip(pipelines, fleet.episodes, strict=True)]
