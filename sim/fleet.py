"""Several vehicles in one world: an episode each, every vehicle a body in the others'.

Each vehicle flies its own :class:`~sim.episode.Episode` (its start and goal from
:func:`sim.worlds.place_vehicles`, its own sensors, noise and realism) in a scene of its
own, where the other vehicles are peer bodies (``Scene.add_peers``) that its camera
renders, its lidar returns from, and it can hit. The episodes keep one clock: every
vehicle senses and decides at a tick before any moves, then each flies the tick's
physics with the others where they are during it (carried on from the tick's start at
their velocity, at most one control period's extrapolation). A
collision between two vehicles ends both; a vehicle that reached its goal hovers there,
one that crashed leaves the air.
"""

from __future__ import annotations

import math

import numpy as np

from foam_common.config import FoamConfig
from foam_common.messages import EpisodeResult
from sim.episode import Episode
from sim.worlds import World, place_vehicles

GONE_M = (0.0, 0.0, -100.0)  # where a crashed vehicle's peer body goes: out of every scene
CRASHED = ("collision", "vehicle-collision", "mover-collision")


class Fleet:
    def __init__(self, world: World, configs: list[FoamConfig], camera: bool = True,
                 lidar: bool = True) -> None:
        self.vids = [c.vehicle_id for c in configs]
        places = place_vehicles(world, len(configs))
        self.episodes: list[Episode] = []
        try:
            for place, cfg in zip(places, configs, strict=True):
                self.episodes.append(Episode(place, cfg, camera=camera, lidar=lidar))
        except BaseException:
            self.close()
            raise
        n = len(self.episodes)
        for k, ep in enumerate(self.episodes):
            others = [j for j in range(n) if j != k]
            ep.scene.add_peers(n - 1, ep.params.radius_m)
            ep.peer_names = [self.vids[j] for j in others]
            ep.peers_at = self._peers_seen_by(others)
        self._tick_pos = np.zeros((n, 3))
        self._tick_vel = np.zeros((n, 3))
        self.min_separation_m = math.inf
        self._snapshot()
        self._place_peers()

    @property
    def latest(self) -> Episode:
        """The episode furthest on: its time is the fleet's (the others ended earlier)."""
        return max(self.episodes, key=lambda ep: ep.time_ns)

    @property
    def over(self) -> bool:
        return all(ep.outcome for ep in self.episodes)

    def _snapshot(self) -> None:
        for k, ep in enumerate(self.episodes):
            self._tick_pos[k] = GONE_M if ep.outcome in CRASHED else ep.quad.pos
            self._tick_vel[k] = 0.0 if ep.outcome else ep.quad.vel
        self._tick_s = self.latest.time_ns / 1e9

    def _peers_seen_by(self, others: list[int]):
        def at(t_s: float) -> list[tuple[float, float, float]]:
            p = self._tick_pos[others] + self._tick_vel[others] * (t_s - self._tick_s)
            return [tuple(float(v) for v in row) for row in p]
        return at

    def _place_peers(self) -> None:
        for ep in self.episodes:
            if ep.peers_at is not None:
                ep.scene.move_peers(ep.peers_at(self._tick_s))

    def advance(self) -> bool:
        """One control period for every vehicle still flying (the tick's positions and
        velocities, which the peers are carried on from, were taken when the last one
        ended); True once all are over."""
        for k, ep in enumerate(self.episodes):
            if not ep.outcome:
                ep.advance()
                if ep.hit_vehicle:  # its scene saw it touch another: that one is hit too
                    self._collide(self.vids.index(ep.hit_vehicle), k)
        self._close_passes()
        self._snapshot()
        self._place_peers()
        return self.over

    def _close_passes(self) -> None:
        """Two vehicles within their radii of each other at the tick collided, whichever
        scene missed it; the closest two came is kept."""
        eps = self.episodes
        for i in range(len(eps)):
            for j in range(i + 1, len(eps)):
                a, b = eps[i], eps[j]
                if a.outcome in CRASHED or b.outcome in CRASHED:
                    continue
                d = float(np.linalg.norm(a.quad.pos - b.quad.pos))
                self.min_separation_m = min(self.min_separation_m, d)
                if d < a.params.radius_m + b.params.radius_m and \
                        (not a.outcome or not b.outcome):
                    self._collide(i, j)
                    self._collide(j, i)

    def _collide(self, k: int, by: int) -> None:
        ep = self.episodes[k]
        if ep.outcome in CRASHED:
            return
        ep.outcome = "vehicle-collision"
        ep.collided_with = f"vehicle {self.vids[by]}"
        ep.collision_position = tuple(float(v) for v in ep.quad.pos)  # type: ignore

    def results(self) -> list[EpisodeResult]:
        return [ep.result() for ep in self.episodes]

    def summary(self) -> dict:
        """The fleet episode as one row (:func:`fleet_summary`)."""
        return fleet_summary([dict(r.__dict__) for r in self.results()], self.min_separation_m)

    def close(self) -> None:
        for ep in self.episodes:
            ep.close()


def fleet_summary(results: list[dict], min_separation_m: float) -> dict:
    """One fleet episode as one row: a success when every vehicle succeeded; otherwise the
    gravest outcome among them (a collision between vehicles first); the mission's time is
    the last arrival, the ratios the vehicles' means; each vehicle's own row under
    ``vehicles``."""
    outcomes = [r["outcome"] for r in results]
    order = ("vehicle-collision", "collision", "mover-collision", "lost", "timeout", "stopped")
    outcome = "success" if all(o == "success" for o in outcomes) else \
        next(o for o in order if o in outcomes)
    ok = outcome == "success"
    return {
        "outcome": outcome,
        "time_s": max(r["time_s"] for r in results),
        "path_length_m": float(np.mean([r["path_length_m"] for r in results])),
        "path_ratio": float(np.mean([r["path_ratio"] for r in results])),
        "mean_deviation_m": float(np.mean([r["mean_deviation_m"] for r in results])),
        "max_deviation_m": max(r["max_deviation_m"] for r in results),
        "min_clearance_m": min(r["min_clearance_m"] for r in results),
        "speed_ratio": float(np.mean([r["speed_ratio"] for r in results])) if ok else 0.0,
        "vehicles_arrived": sum(o == "success" for o in outcomes),
        "vehicle_collisions": sum(o == "vehicle-collision" for o in outcomes),
        "min_separation_m": min_separation_m if math.isfinite(min_separation_m) else None,
        "collided_with": "; ".join(f"{k + 1}: {r['collided_with']}"
                                   for k, r in enumerate(results) if r["collided_with"]),
        "command_latency_ms_p50": float(np.median([r["command_latency_ms_p50"]
                                                   for r in results])),
        "command_latency_ms_p99": max(r["command_latency_ms_p99"] for r in results),
        "vehicles": results,
    }
