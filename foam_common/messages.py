"""Every message that crosses a process boundary, as frozen dataclasses.

Frames: the world is ENU (x east, y north, z up, yaw counter-clockwise from +x,
radians). The body frame is FLU (x forward, y left, z up). NED exists only inside
the MAVLink bridge. Sectors are numbered left to right across the image (index 0
is the leftmost sector in code, "sector 1" in the paper); the median sector looks
straight ahead.

Every message carries ``stamp_ns`` (time of validity of its data, in the clock the
producer runs on: wall clock, or sim time in lockstep) and ``seq``. A message derived
from another carries the stamp of its input, so latency can be measured anywhere.

Messages do not pack themselves: ``foam_common.codec`` owns the wire format. The
``metadata`` on each field is the codec's validation schema: ``lo``/``hi`` bounds,
``inf`` when +inf is a legal value, ``choices`` for strings, ``same_len`` to tie a
vector's length to another field's.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

MAX_SECTORS = 63
MAX_BEAMS = 16384
MAX_IMAGE_BYTES = 8 * 1024 * 1024

SENSOR_SOURCES = ("camera", "lidar")
PLANNER_MODES = ("idle", "climb", "cruise", "avoid", "stop", "arrived", "failsafe")
SENSOR_SETS = ("fused", "lidar-only", "camera-only", "none")
IMAGE_ENCODINGS = ("mono8", "jpeg")


def spec(default: Any = dataclasses.MISSING, **kw: Any) -> Any:
    """A dataclass field carrying its validation schema for the codec."""
    return field(default=default, metadata=kw)


class _Message:
    """Field-wise equality that also compares numpy arrays by value."""

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        for f in fields(self):  # type: ignore[arg-type]
            a, b = getattr(self, f.name), getattr(other, f.name)
            if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
                if not np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True):
                    return False
            elif a != b and not (_is_nan(a) and _is_nan(b)):
                return False
        return True

    __hash__ = None  # type: ignore[assignment]


def _is_nan(x: object) -> bool:
    return isinstance(x, float) and math.isnan(x)


@dataclass(frozen=True, eq=False)
class Image(_Message):
    """A camera frame. ``mono8``: row-major uint8, ``width_px * height_px`` bytes."""

    stamp_ns: int = spec(lo=0)
    seq: int = spec(lo=0)
    width_px: int = spec(lo=1, hi=8192)
    height_px: int = spec(lo=1, hi=8192)
    encoding: str = spec(choices=IMAGE_ENCODINGS)
    data: bytes = spec(max_len=MAX_IMAGE_BYTES)
    hfov_rad: float = spec(lo=0.05, hi=math.pi)

    def __post_init__(self) -> None:
        if self.encoding == "mono8" and len(self.data) != self.width_px * self.height_px:
            raise ValueError(
                f"Image.data: mono8 needs {self.width_px * self.height_px} bytes, "
                f"got {len(self.data)}"
            )

    def to_array(self) -> np.ndarray:
        """The frame as an (H, W) uint8 array (zero-copy for mono8)."""
        if self.encoding == "mono8":
            return np.frombuffer(self.data, np.uint8).reshape(self.height_px, self.width_px)
        import cv2  # only JPEG needs OpenCV here

        arr = cv2.imdecode(np.frombuffer(self.data, np.uint8), cv2.IMREAD_GRAYSCALE)
        if arr is None:
            raise ValueError("Image.data: not a decodable JPEG")
        return arr

    def to_jpeg(self, quality: int = 80) -> bytes:
        """The frame as JPEG bytes (as they are when it is one already)."""
        if self.encoding == "jpeg":
            return self.data
        import cv2

        return cv2.imencode(".jpg", self.to_array(), [cv2.IMWRITE_JPEG_QUALITY, quality])[1] \
            .tobytes()


@dataclass(frozen=True, eq=False)
class LidarScan(_Message):
    """A planar scan in the body frame (FLU).

    Beam ``k`` points at ``angle_min_rad + k * angle_increment_rad``, counter-clockwise
    from the nose seen from above (ROS LaserScan convention). Drivers whose angles run
    clockwise (RPLIDAR) convert before publishing. A range of 0, NaN or +inf is "no
    return", never an obstacle at 0 m.
    """

    stamp_ns: int = spec(lo=0)
    seq: int = spec(lo=0)
    angle_min_rad: float = spec(lo=-2 * math.pi, hi=2 * math.pi)
    angle_increment_rad: float = spec(lo=1e-5, hi=math.pi)
    range_max_m: float = spec(lo=0.1, hi=1000.0)
    ranges_m: np.ndarray = spec(dtype="float32", max_len=MAX_BEAMS, nonfinite_ok=True)
    # The time from beam k to beam k + 1, as a real driver gives it (ROS LaserScan's
    # time_increment): beam k was measured at ``stamp_ns + (k - k0) * time_increment_s``,
    # k0 = 0 when positive (a counter-clockwise scanner), N - 1 when negative (clockwise:
    # the last beam first), so ``stamp_ns`` is the turn's first sample. 0: an
    # instantaneous scan; None: a driver that gives no timing (flown as instantaneous).
    time_increment_s: float | None = spec(default=None, optional=True, lo=-0.01, hi=0.01)

    def beam_times_ns(self) -> np.ndarray:
        """When each beam was measured (all at ``stamp_ns`` without timing)."""
        n = self.ranges_m.size
        dt = self.time_increment_s or 0.0
        k0 = 0 if dt >= 0 else n - 1
        return self.stamp_ns + np.round((np.arange(n) - k0) * dt * 1e9).astype(np.int64)


@dataclass(frozen=True, eq=False)
class SectorOccupancy(_Message):
    """Per-sector occupancy from one sensor (paper eq. 1 or eq. 2).

    ``occupancy`` sums to 1 (or is all zero). ``unknown`` marks sectors the sensor could
    not judge (too few features, no beams). ``feature_count`` is the camera's features
    per sector (0 for the lidar). ``nearest_range_m`` is the lidar's nearest return per
    sector (+inf when none); the camera's metric depth (foam mode) gives its nearest
    obstacle feature, eq. 1 alone +inf. ``free_distance_m`` is how far the vehicle can
    fly along the sector's centre before its clearance corridor meets a return (+inf when
    clear); for the camera also no further than its view is known free.
    """

    stamp_ns: int = spec(lo=0)
    seq: int = spec(lo=0)
    source: str = spec(choices=SENSOR_SOURCES)
    hfov_rad: float = spec(lo=0.05, hi=2 * math.pi)
    occupancy: tuple[float, ...] = spec(lo=0.0, hi=1.0, min_len=1, max_len=MAX_SECTORS)
    unknown: tuple[bool, ...] = spec(same_len="occupancy")
    feature_count: tuple[int, ...] = spec(lo=0, same_len="occupancy")
    nearest_range_m: tuple[float, ...] = spec(lo=0.0, inf=True, same_len="occupancy")
    free_distance_m: tuple[float, ...] = spec(lo=0.0, inf=True, same_len="occupancy")
    # The sensor's whole view for planners that look beyond the sectors: per bearing bin all
    # round (bin k centred on -pi + (k + 0.5) * 2 pi / K, FLU), the nearest obstacle (+inf:
    # none, to the sensor's full range) and how far the sensor could see there (+inf, or
    # the range at which a tilted beam met the ground; the camera's depth: 0 outside its
    # view). None from eq. 1 alone.
    polar_range_m: np.ndarray | None = spec(default=None, optional=True, dtype="float32",
                                            max_len=MAX_BEAMS, nonfinite_ok=True)
    polar_seen_m: np.ndarray | None = spec(default=None, optional=True, dtype="float32",
                                           same_len="polar_range_m", nonfinite_ok=True)
    # The camera's depth (foam mode): per sector the share of its features whose depth
    # the parallax resolved, 0 (none: the free distance is a lower bound) to 1. None from
    # the lidar and from eq. 1 alone.
    depth_confidence: tuple[float, ...] | None = spec(default=None, optional=True, lo=0.0,
                                                      hi=1.0, same_len="occupancy")

    def __post_init__(self) -> None:
        for name in ("polar_range_m", "polar_seen_m"):
            v = getattr(self, name)
            if v is not None and not (np.asarray(v) >= 0).all():  # NaN fails >= too
                raise ValueError(f"SectorOccupancy.{name}: a negative or NaN range")

    @property
    def sectors(self) -> int:
        return len(self.occupancy)


@dataclass(frozen=True, eq=False)
class VehicleState(_Message):
    """Vehicle pose and motion in ENU; attitude as roll/pitch/yaw of FLU in ENU."""

    stamp_ns: int = spec(lo=0)
    seq: int = spec(lo=0)
    position_enu_m: tuple[float, float, float] = spec(lo=-1e6, hi=1e6)
    velocity_enu_m_s: tuple[float, float, float] = spec(lo=-200.0, hi=200.0)
    roll_rad: float = spec(lo=-math.pi, hi=math.pi)
    pitch_rad: float = spec(lo=-math.pi, hi=math.pi)
    yaw_rad: float = spec(lo=-2 * math.pi, hi=2 * math.pi)
    yaw_rate_rad_s: float = spec(lo=-50.0, hi=50.0)
    armed: bool = spec()
    mode: str = spec(max_len=32)


@dataclass(frozen=True, eq=False)
class VelocityCommand(_Message):
    """What the planner asks of the autopilot: horizontal speed along ``course_rad``,
    nose to ``yaw_rad`` (both ENU, CCW from east), hold ``altitude_m``.

    ``source_stamp_ns`` is the oldest sensor stamp the decision used, so a consumer can
    tell how stale the perception behind it is. ``hold`` asks for zero velocity.
    """

    stamp_ns: int = spec(lo=0)
    seq: int = spec(lo=0)
    source_stamp_ns: int = spec(lo=0)
    speed_m_s: float = spec(lo=0.0, hi=50.0)
    course_rad: float = spec(lo=-4 * math.pi, hi=4 * math.pi)
    yaw_rad: float = spec(lo=-4 * math.pi, hi=4 * math.pi)
    altitude_m: float = spec(lo=-100.0, hi=1000.0)
    hold: bool = spec()


@dataclass(frozen=True, eq=False)
class PlannerDecision(_Message):
    """Why the planner commanded what it did: the fused map, the sectors, the mode."""

    stamp_ns: int = spec(lo=0)
    seq: int = spec(lo=0)
    source_stamp_ns: int = spec(lo=0)
    fused_occupancy: tuple[float, ...] = spec(lo=0.0, hi=2.0, min_len=1, max_len=MAX_SECTORS)
    blocked: tuple[bool, ...] = spec(same_len="fused_occupancy")
    chosen_sector: int = spec(lo=-1, hi=MAX_SECTORS)
    desired_sector: int = spec(lo=-1, hi=MAX_SECTORS)
    mode: str = spec(choices=PLANNER_MODES)
    sensors: str = spec(choices=SENSOR_SETS)
    speed_cap_m_s: float = spec(lo=0.0, hi=50.0)
    distance_to_goal_m: float = spec(lo=0.0, inf=True)
    reason: str = spec(max_len=200)
    commanded: bool = spec()  # a VelocityCommand went out with this decision


@dataclass(frozen=True, eq=False)
class Goal(_Message):
    """Fly to ``position_enu_m`` (z is the altitude to hold) at ``speed_m_s``.

    ``start_enu_m`` anchors the start–goal line the planner stays close to; when it
    is ``None`` the planner takes the vehicle's position when the goal arrives.
    """

    stamp_ns: int = spec(lo=0)
    seq: int = spec(lo=0)
    position_enu_m: tuple[float, float, float] = spec(lo=-1e6, hi=1e6)
    speed_m_s: float = spec(lo=0.0, hi=50.0)
    acceptance_radius_m: float = spec(lo=0.05, hi=100.0)
    start_enu_m: tuple[float, float, float] | None = spec(lo=-1e6, hi=1e6, optional=True)


LINK_STATES = ("connecting", "waiting", "streaming", "hold", "lost", "replay")


@dataclass(frozen=True, eq=False)
class LinkStatus(_Message):
    """The MAVLink bridge's view of the autopilot link, published on every transition."""

    stamp_ns: int = spec(lo=0)
    seq: int = spec(lo=0)
    link: str = spec(choices=LINK_STATES)
    autopilot: str = spec(max_len=16)
    mode: str = spec(max_len=32)
    armed: bool = spec()
    reason: str = spec(max_len=200)


EPISODE_COMMANDS = ("reset", "stop")
# lost: further than LOST_BEYOND_BOUNDS_M outside the world, flying away from the goal
# mover-collision: hit by, or flown into, an obstacle that moves
# vehicle-collision: two vehicles of a fleet touched (an outcome of both)
EPISODE_OUTCOMES = ("success", "collision", "mover-collision", "vehicle-collision", "timeout",
                    "lost", "stopped")


@dataclass(frozen=True, eq=False)
class SimClock(_Message):
    """The simulator's clock; ``stamp_ns`` is sim time."""

    stamp_ns: int = spec(lo=0)
    seq: int = spec(lo=0)
    tick: int = spec(lo=0)
    real_time_factor: float = spec(lo=0.0, hi=1e6)


@dataclass(frozen=True, eq=False)
class LockstepTick(_Message):
    """The sim in lockstep, before each state: the newest occupancy stamps it holds
    (-1: none). The planner decides on the state of ``stamp_ns`` once its own
    occupancies are as new, waiting at most ``wait_s`` (sim/lockstep.py)."""

    stamp_ns: int = spec(lo=0)
    seq: int = spec(lo=0)
    camera_stamp_ns: int = spec(lo=-1)
    lidar_stamp_ns: int = spec(lo=-1)
    wait_s: float = spec(lo=0.0, hi=3600.0)

    def satisfied_by(self, camera: SectorOccupancy | None, lidar: SectorOccupancy | None
                     ) -> bool:
        """The planner holds occupancies at least as new as the sim's."""
        def newer(occ: SectorOccupancy | None, want_ns: int) -> bool:
            return want_ns < 0 or (occ is not None and occ.stamp_ns >= want_ns)

        return newer(camera, self.camera_stamp_ns) and newer(lidar, self.lidar_stamp_ns)


@dataclass(frozen=True, eq=False)
class EpisodeControl(_Message):
    """Reset the sim to a world and seed, or stop the running episode."""

    stamp_ns: int = spec(lo=0)
    seq: int = spec(lo=0)
    command: str = spec(choices=EPISODE_COMMANDS)
    world: str = spec(max_len=256)
    world_seed: int = spec(lo=0, hi=2**31)
    speed_m_s: float = spec(lo=0.0, hi=50.0)
    altitude_m: float = spec(lo=0.1, hi=1000.0)


@dataclass(frozen=True, eq=False)
class EpisodeResult(_Message):
    """How an episode ended and how well it flew."""

    stamp_ns: int = spec(lo=0)
    seq: int = spec(lo=0)
    world: str = spec(max_len=256)
    world_seed: int = spec(lo=0, hi=2**31)
    outcome: str = spec(choices=EPISODE_OUTCOMES)
    time_s: float = spec(lo=0.0, hi=1e6)
    path_length_m: float = spec(lo=0.0, hi=1e7)
    path_ratio: float = spec(lo=0.0, hi=1e6)
    mean_deviation_m: float = spec(lo=0.0, hi=1e6)
    max_deviation_m: float = spec(lo=0.0, hi=1e6)
    min_clearance_m: float = spec(lo=-10.0, hi=1e6, inf=True)
    collision_position_enu_m: tuple[float, float, float] | None = spec(
        lo=-1e6, hi=1e6, optional=True)
    collided_with: str = spec(max_len=64)
    command_latency_ms_p50: float = spec(lo=0.0, hi=1e9)
    command_latency_ms_p99: float = spec(lo=0.0, hi=1e9)
    # straight start-goal distance / (time x commanded speed): 1 = flown at the commanded
    # speed along the line; 0 unless it succeeded
    speed_ratio: float = spec(lo=0.0, hi=1e3, default=0.0)


MAX_OBSTACLE_VALUES = 6 * 4096


@dataclass(frozen=True, eq=False)
class WorldGeometry(_Message):
    """The sim's world as primitives, once per episode, for viewers and recorders (they
    then need no simulator installed). Flat float32 arrays, row after row, ENU metres and
    radians: ``cylinders`` x, y, radius, height; ``limbs`` x, y, z (where a limb leaves its
    trunk), yaw, length, radius; ``boxes`` x, y, size x, size y, height, yaw, lidar-dark
    (1: glass, the lidar sees through it)."""

    stamp_ns: int = spec(lo=0)
    seq: int = spec(lo=0)
    world: str = spec(max_len=256)
    world_seed: int = spec(lo=0, hi=2**31)
    goal_enu_m: tuple[float, float, float] = spec(lo=-1e6, hi=1e6, min_len=3, max_len=3)
    cylinders: np.ndarray = spec(dtype="float32", max_len=MAX_OBSTACLE_VALUES)
    limbs: np.ndarray = spec(dtype="float32", max_len=MAX_OBSTACLE_VALUES)
    boxes: np.ndarray = spec(dtype="float32", max_len=MAX_OBSTACLE_VALUES)

    def rows(self, name: str) -> np.ndarray:
        """``cylinders``, ``limbs`` or ``boxes`` as an (N, columns) array."""
        width = {"cylinders": 4, "limbs": 6, "boxes": 7}[name]
        return np.asarray(getattr(self, name), np.float64).reshape(-1, width)


MESSAGE_TYPES: dict[str, type] = {
    cls.__name__: cls
    for cls in (Image, LidarScan, SectorOccupancy, VehicleState, VelocityCommand,
                PlannerDecision, Goal, LinkStatus, SimClock, LockstepTick, EpisodeControl,
                EpisodeResult, WorldGeometry)
}
