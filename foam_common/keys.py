"""Every Zenoh key expression of the system, in one place.

Vehicle keys are namespaced by vehicle id (``foam/{vid}/...``) so a fleet can share
one Zenoh network; the simulator's keys live under ``foam/sim/``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

DEFAULT_VEHICLE_ID = "uav1"
_VID = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


def check_vehicle_id(vid: str) -> str:
    if not _VID.match(vid):
        raise ValueError(f"vehicle_id = {vid!r}: must be 1-64 characters of A-Z a-z 0-9 _ -")
    return vid


def vehicle_ids(count: int, first: str = DEFAULT_VEHICLE_ID) -> list[str]:
    """A fleet's vehicle ids: ``first`` alone, or uav1 ... uavN."""
    return [first] if count == 1 else [f"uav{k + 1}" for k in range(count)]


@dataclass(frozen=True)
class Keys:
    """The key space of one vehicle."""

    vid: str = DEFAULT_VEHICLE_ID

    def __post_init__(self) -> None:
        check_vehicle_id(self.vid)

    @property
    def root(self) -> str:
        return f"foam/{self.vid}"

    # sensors (drivers or the sim)
    @property
    def image(self) -> str:
        return f"{self.root}/sensor/camera/image"

    @property
    def scan(self) -> str:
        return f"{self.root}/sensor/lidar/scan"

    # perception
    @property
    def camera_occupancy(self) -> str:
        return f"{self.root}/perception/camera/occupancy"

    @property
    def lidar_occupancy(self) -> str:
        return f"{self.root}/perception/lidar/occupancy"

    # vehicle, planner, mission
    @property
    def state(self) -> str:
        return f"{self.root}/state"

    @property
    def command(self) -> str:
        return f"{self.root}/planner/command"

    @property
    def decision(self) -> str:
        return f"{self.root}/planner/decision"

    @property
    def goal(self) -> str:
        return f"{self.root}/mission/goal"

    @property
    def link(self) -> str:
        return f"{self.root}/mavlink/link"

    @property
    def lockstep_tick(self) -> str:
        """The sim in lockstep, before each state of this vehicle."""
        return f"{self.root}/sim/lockstep/tick"

    @property
    def traffic(self) -> str:
        return ALL_STATES

    # presence and introspection
    def health(self, service: str) -> str:
        return f"{self.root}/health/{service}"

    @property
    def health_all(self) -> str:
        return f"{self.root}/health/*"

    def status(self, service: str) -> str:
        return f"{self.root}/status/{service}"

    @property
    def status_all(self) -> str:
        return f"{self.root}/status/*"


ALL_STATES = "foam/*/state"  # every vehicle's state on the network: a fleet's traffic


def gives_way(vid: str, to: str) -> bool:
    """Right of way in a fleet: a vehicle gives way to those whose ids come before its own
    (uav2 to uav1, uav10 after uav9), and the first flies on (were both of two to dodge,
    each would dodge into the other's new way)."""
    def order(v: str) -> tuple:
        return tuple(int(p) if p.isdigit() else p for p in re.split(r"(\d+)", v))
    return order(to) < order(vid)


def vehicle_of(key: str) -> str:
    """The vehicle id of a vehicle key (``foam/<vid>/...``)."""
    return key.split("/", 2)[1]


class SimKeys:
    """The simulator's own keys (clock, episodes)."""

    clock = "foam/sim/clock"
    episode_control = "foam/sim/episode/control"
    episode_result = "foam/sim/episode/result"
    episode_started = "foam/sim/episode/started"  # an EpisodeControl "reset": which world
    world = "foam/sim/episode/world"  # its WorldGeometry, for viewers
