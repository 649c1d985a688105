"""One episode: a world, the vehicle, its sensors, the clock and the metrics.

The tick protocol, the same whether the cores run in this process or as services:

1. :meth:`Episode.sensors` renders the camera frame and casts the lidar turn *due* at
   this tick (stamped with the tick's sim time); perception sees the state of the
   previous tick, as a real driver would.
2. :meth:`Episode.state` is the vehicle state at this tick; the planner answers it.
3. :meth:`Episode.apply` takes the command, :meth:`Episode.advance` runs the physics
   steps of one control period and checks collision, arrival and timeout.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from foam_common.config import FoamConfig, parse_faults, parse_resolution
from foam_common.messages import (
    EpisodeResult,
    Goal,
    Image,
    LidarScan,
    VehicleState,
    VelocityCommand,
)
from foam_common.setpoints import SETPOINT_LOSS_S, VelocityTargetEnu, target_of_command
from sim.camera_effects import Delivery, WebcamEffects
from sim.estimate import StateEstimate
from sim.scene import Scene
from sim.sensors import Camera, Lidar, LidarReturns
from sim.vehicle import Quadcopter, VehicleParams
from sim.wind import Wind
from sim.worlds import World

log = logging.getLogger(__name__)
NS_PER_S = 1_000_000_000
ACCEPTANCE_RADIUS_M = 1.0
LANDED_START_Z_M = 0.31  # resting on the ground: the collision sphere's radius and a bit
SOFT_TOUCH_M_S = 1.0  # ground contact slower than this is standing or landing, not a crash
LOST_BEYOND_BOUNDS_M = 25.0  # this far outside the world's bounds the episode is lost


@dataclass
class Sample:
    t_s: float
    x_m: float
    y_m: float
    z_m: float
    speed_m_s: float
    yaw_rad: float


@dataclass
class Trace:
    """What happened, for metrics and pictures."""

    samples: list[Sample] = field(default_factory=list)
    latencies_ms: list[float] = field(default_factory=list)
    min_clearance_m: float = math.inf


class Episode:
    def __init__(self, world: World, config: FoamConfig, speed_m_s: float | None = None,
                 params: VehicleParams | None = None, use_egl: bool | None = None,
                 camera: bool = True, lidar: bool = True) -> None:
        """The sim reads ``config.sim``; the sensors' geometry comes from the settings the
        services read: the camera's field of view (``sectors.hfov_deg``), where the camera
        sits (``camera.mount_forward_m``) and the lidar (``lidar.mount_height_m``)."""
        cfg = config.sim
        if cfg.physics_hz % cfg.control_hz:
            raise ValueError(f"sim.physics_hz = {cfg.physics_hz} must be a multiple of "
                             f"sim.control_hz = {cfg.control_hz}")
        self.world, self.config, self.cfg = world, config, cfg
        self.params = params or VehicleParams()
        self.speed_m_s = cfg.speed_m_s if speed_m_s is None else speed_m_s
        w, h = parse_resolution(cfg.camera_resolution, "sim.camera_resolution")
        if use_egl is None:
            use_egl = renderer_wants_egl(cfg.renderer, w * h)
        self.scene = Scene(world, textureless=cfg.textureless, use_egl=use_egl)
        self.substeps = cfg.physics_hz // cfg.control_hz
        pb_dt = 1.0 / cfg.physics_hz
        import pybullet as pb  # the scene owns the client; only the time step is set here

        pb.setTimeStep(pb_dt, physicsClientId=self.scene.cid)
        sx, sy = world.start_xy_m
        self.start_landed = cfg.start_landed
        z0 = LANDED_START_Z_M if cfg.start_landed else world.altitude_m
        self.quad = Quadcopter(self.scene, self.params, sx, sy, z0, world.start_yaw_rad, pb_dt)
        self.quad.setpoint = VelocityTargetEnu(0.0, 0.0, world.start_yaw_rad, z0)
        self.quad.motors_on = not cfg.start_landed
        self.arrived = False
        rng = np.random.default_rng(world.seed)
        self.hfov = config.sectors.hfov_rad
        self.camera = Camera(self.scene, w, h, self.hfov, cfg.pixel_noise, True,
                             np.random.default_rng(rng.integers(2**31)),
                             config.camera.mount_forward_m)
        self.lidar = Lidar(self.scene, cfg.lidar_beams, cfg.lidar_range_m, cfg.lidar_noise_m,
                           cfg.lidar_dropout, np.random.default_rng(rng.integers(2**31)),
                           self.params.radius_m + 0.02, config.lidar.mount_height_m)
        self.camera_on, self.lidar_on = camera, lidar
        self._realism(config, rng, w)
        self.faults = parse_faults(cfg.faults)
        self._frozen: np.ndarray | None = None
        # added to every stamp the episode publishes: 0 keeps sim time (lockstep); a wall
        # clock epoch makes the sensors look like real drivers (the MAVLink loop)
        self.stamp_offset_ns = 0
        self.tick = 0
        self.time_ns = 0
        self.control_ns = NS_PER_S // cfg.control_hz
        self._next_camera_ns = 0
        self._next_lidar_ns = 0
        self._seq = 0
        self.trace = Trace()
        self.outcome: str | None = None
        self.collided_with = ""
        self.collision_position: tuple[float, float, float] | None = None
        self.last_command: VelocityCommand | None = None
        # a fleet's other vehicles (sim/fleet.py): where they are at a sim time [s]
        self.peers_at: Callable[[float], list[tuple[float, float, float]]] | None = None
        self.peer_names: list[str] = []
        self.hit_vehicle = ""  # the fleet's vehicle this one touched
        self._record()

    def _realism(self, config: FoamConfig, rng: np.random.Generator, width: int) -> None:
        """The realism profile's factors (sim/camera_effects.py, sim/estimate.py,
        sim/wind.py; the rotating lidar and its returns in sim/sensors.py), each from its
        own generator, drawn after the ideal world's so that it stays as it was."""
        rc, profile, cfg = config.realism, config.sim.realism, config.sim
        streams = [np.random.default_rng(s) for s in rng.integers(2**31, size=5)]
        if rc.on("lidar_returns", profile):
            self.lidar.returns = LidarReturns(cfg.lidar_range_m, rc.lidar_dark_range_m,
                                              math.radians(rc.lidar_grazing_deg),
                                              rc.lidar_range_sigma_m, rc.lidar_resolution_m)
        self.lidar_rotates = rc.on("lidar_rotation", profile)
        if self.lidar_rotates:
            self.lidar.time_increment_s = -1.0 / (cfg.lidar_hz * self.lidar.beams)
        effects = WebcamEffects(rc, profile, width, self.hfov, 1.0 / cfg.camera_hz, streams[0])
        self.camera.effects = effects if effects.active else None
        self.delivery = Delivery(rc.camera_delay_s, rc.camera_drop, streams[1]) \
            if rc.on("camera_delivery", profile) else None
        self.estimate = StateEstimate(rc, streams[2], 1.0 / cfg.control_hz) \
            if rc.on("state_estimate", profile) else None
        self.wind = Wind(streams[3], rc.wind_mean_m_s, rc.wind_gust_sigma_m_s,
                         rc.wind_gust_length_m) if rc.on("wind", profile) else None
        self._state_tick: tuple[int, VehicleState] | None = None

    @property
    def stamp_ns(self) -> int:
        """The stamp of what the episode publishes now."""
        return self.time_ns + self.stamp_offset_ns

    # ------------------------------------------------------------ the tick protocol

    def sensors(self) -> tuple[Image | None, LidarScan | None]:
        """The camera frame and lidar turn due at this tick (None when not due)."""
        image = scan = None
        self._seq += 1
        active = {kind for kind, t_s in self.faults if self.time_ns >= t_s * NS_PER_S}
        if self.camera_on and self.time_ns >= self._next_camera_ns and \
                "camera-loss" not in active:
            self._next_camera_ns += int(NS_PER_S / self.cfg.camera_hz)
            if "camera-freeze" in active and self._frozen is not None:
                frame = self._frozen  # a driver handing out the same buffer again
            else:
                frame = self.camera.render(self.quad)
                self._frozen = frame
            image = Image(stamp_ns=self.stamp_ns, seq=self._seq, width_px=frame.shape[1],
                          height_px=frame.shape[0], encoding="mono8", data=frame.tobytes(),
                          hfov_rad=self.hfov)
        if self.delivery is not None:  # handed over late, or never
            if image is not None:
                self.delivery.capture(self.stamp_ns, image)
            image = self.delivery.due(self.stamp_ns)
        if self.lidar_on and self.time_ns >= self._next_lidar_ns and "lidar-loss" not in active:
            self._next_lidar_ns += int(NS_PER_S / self.cfg.lidar_hz)
            if self.lidar_rotates:  # the turn that just ended, and the next one begins
                done = self.lidar.finished_turn()
                self.lidar.start_turn(self.time_ns, self.quad)
                if done is not None:
                    scan = self._scan(done[0] + self.stamp_offset_ns, done[1], active)
            else:
                scan = self._scan(self.stamp_ns, self.lidar.scan(self.quad), active)
        return image, scan

    def _scan(self, stamp_ns: int, ranges: np.ndarray, active: set[str]) -> LidarScan:
        if "lidar-zeros" in active:
            ranges = np.zeros_like(ranges)
        elif "lidar-max" in active:
            ranges = np.full_like(ranges, self.lidar.range_m)
        return LidarScan(stamp_ns=stamp_ns, seq=self._seq, angle_min_rad=self.lidar.angle_min,
                         angle_increment_rad=self.lidar.increment,
                         range_max_m=self.lidar.range_m, ranges_m=ranges,
                         time_increment_s=self.lidar.time_increment_s)

    def truth(self) -> VehicleState:
        """The vehicle's true state now."""
        q = self.quad
        return VehicleState(
            stamp_ns=self.stamp_ns, seq=self.tick, position_enu_m=tuple(float(v) for v in q.pos),
            velocity_enu_m_s=tuple(float(v) for v in q.vel), roll_rad=float(q.roll),
            pitch_rad=float(q.pitch), yaw_rad=float(q.yaw),
            yaw_rate_rad_s=float(np.clip(q.yaw_rate_rad_s, -50, 50)), armed=True,
            mode="OFFBOARD")

    def state(self) -> VehicleState:
        """The state published at this tick: the truth, or with the realism profile's
        state estimate the autopilot's estimate of it (one per tick)."""
        if self.estimate is None:
            return self.truth()
        if self._state_tick is None or self._state_tick[0] != self.tick:
            self._state_tick = (self.tick, self.estimate.state(self.truth()))
        return self._state_tick[1]

    def goal(self, seq: int = 0) -> Goal:
        gx, gy = self.world.goal_xy_m
        sx, sy = self.world.start_xy_m
        alt = self.world.altitude_m
        return Goal(stamp_ns=self.stamp_ns, seq=seq, position_enu_m=(gx, gy, alt),
                    speed_m_s=self.speed_m_s, acceptance_radius_m=ACCEPTANCE_RADIUS_M,
                    start_enu_m=(sx, sy, alt))

    def apply(self, command: VelocityCommand | None, latency_ms: float | None = None) -> None:
        """Use ``command`` from now on. None keeps the last one, as an autopilot would,
        until it is ``SETPOINT_LOSS_S`` old: then the vehicle holds where it is."""
        last = self.last_command
        if command is None and last is not None and not last.hold and \
                (self.stamp_ns - last.stamp_ns) / NS_PER_S > SETPOINT_LOSS_S:
            log.warning("no setpoint for %.1f s: holding", SETPOINT_LOSS_S)
            command = VelocityCommand(self.stamp_ns, last.seq, last.source_stamp_ns, 0.0,
                                      last.course_rad, self.quad.setpoint.yaw_enu_rad,
                                      last.altitude_m, True)
        if command is not None:
            self.last_command = command
            self.quad.setpoint = target_of_command(command, self.quad.setpoint.yaw_enu_rad)
        if latency_ms is not None:
            self.trace.latencies_ms.append(latency_ms)

    def advance(self) -> str | None:
        """One control period of physics; the outcome once the episode is over."""
        if self.outcome:
            return self.outcome
        step_ns = self.control_ns // self.substeps
        for k in range(self.substeps):
            if self.wind is not None:
                self.quad.wind = self.wind.step(step_ns / NS_PER_S, self.quad.vel)
            if self.scene.mover_ids:
                self.scene.move_movers((self.time_ns + k * step_ns) / NS_PER_S)
            if self.peers_at is not None:
                self.scene.move_peers(self.peers_at((self.time_ns + k * step_ns) / NS_PER_S))
            self.quad.step()
            if self.lidar_rotates:  # the beams due in this step, from the pose now
                self.lidar.sweep(self.time_ns + (k + 1) * step_ns, self.quad)
            touching = self.quad.contacts()
            if touching and self.start_landed and touching == [self.scene.ground_id] and \
                    float(np.linalg.norm(self.quad.vel)) < SOFT_TOUCH_M_S:
                continue  # standing, taking off or landing: the ground is no obstacle
            if touching:
                self._end_collision(touching[0])
                break
        self.tick += 1
        self.time_ns = self.tick * self.control_ns
        self._record()
        if self.outcome:
            return self.outcome
        at_goal = math.dist(self.quad.pos[:2], self.world.goal_xy_m) <= ACCEPTANCE_RADIUS_M
        self.arrived = self.arrived or at_goal
        if self.start_landed:  # a whole mission: on the ground again, motors off, near it
            q = self.quad
            if self.arrived and not q.motors_on and q.pos[2] < 0.5 and \
                    float(np.linalg.norm(q.vel)) < 0.2 and \
                    math.dist(q.pos[:2], self.world.goal_xy_m) <= 3 * ACCEPTANCE_RADIUS_M:
                self.outcome = "success"
        elif at_goal:
            self.outcome = "success"
        elif self.time_ns / NS_PER_S >= self.cfg.t_max_s:
            self.outcome = "timeout"
        elif self._lost():
            self.outcome = "lost"
        return self.outcome

    def _lost(self) -> bool:
        """Far outside the world and not coming back (a planner that never turns to the
        goal, like Algorithm 1 read literally): ending here saves the rest of the timeout."""
        x0, y0, x1, y1 = self.world.bounds_m
        x, y = self.quad.pos[:2]
        outside = max(x0 - x, x - x1, y0 - y, y - y1)
        return bool(outside > LOST_BEYOND_BOUNDS_M)

    def stop(self) -> None:
        self.outcome = self.outcome or "stopped"

    # ------------------------------------------------------------ metrics

    def _end_collision(self, body: int) -> None:
        self.outcome = "collision"
        self.collided_with = "ground" if body == self.scene.ground_id else \
            self.scene.obstacle_ids.get(body, f"body {body}")
        if body in self.scene.mover_ids:  # hit by, or flown into, something that moves
            k = self.scene.mover_ids[body]
            self.outcome = "mover-collision"
            self.collided_with = f"mover {k} ({self.world.movers[k].kind})"
        if body in self.scene.peer_ids:  # another vehicle of the fleet (sim/fleet.py)
            self.outcome = "vehicle-collision"
            self.hit_vehicle = self.peer_names[self.scene.peer_ids[body]]
            self.collided_with = f"vehicle {self.hit_vehicle}"
        self.collision_position = tuple(float(v) for v in self.quad.pos)  # type: ignore

    def _record(self) -> None:
        q = self.quad
        self.trace.samples.append(Sample(self.time_ns / NS_PER_S, float(q.pos[0]),
                                         float(q.pos[1]), float(q.pos[2]),
                                         float(np.hypot(*q.vel[:2])), float(q.yaw)))
        c = self.world.clearance_m(float(q.pos[0]), float(q.pos[1]), float(q.pos[2]),
                                   self.time_ns / NS_PER_S) - \
            self.params.radius_m
        self.trace.min_clearance_m = min(self.trace.min_clearance_m, c)

    def result(self) -> EpisodeResult:
        xy = np.array([[s.x_m, s.y_m] for s in self.trace.samples])
        path = float(np.sum(np.hypot(*np.diff(xy, axis=0).T))) if len(xy) > 1 else 0.0
        dev = deviation_from_line(xy, np.array(self.world.start_xy_m),
                                  np.array(self.world.goal_xy_m))
        lat = np.array(self.trace.latencies_ms) if self.trace.latencies_ms else np.zeros(1)
        return EpisodeResult(
            stamp_ns=self.time_ns, seq=self.tick, world=self.world.name,
            world_seed=self.world.seed, outcome=self.outcome or "stopped",
            time_s=self.time_ns / NS_PER_S, path_length_m=path,
            path_ratio=path_ratio(path, self.world.course_length_m),
            mean_deviation_m=float(dev.mean()) if len(dev) else 0.0,
            max_deviation_m=float(dev.max()) if len(dev) else 0.0,
            min_clearance_m=float(max(self.trace.min_clearance_m, -10.0)),
            collision_position_enu_m=self.collision_position,
            collided_with=self.collided_with,
            command_latency_ms_p50=float(np.percentile(lat, 50)),
            command_latency_ms_p99=float(np.percentile(lat, 99)),
            speed_ratio=speed_ratio(self.world.course_length_m, self.time_ns / NS_PER_S,
                                    self.speed_m_s) if self.outcome == "success" else 0.0)

    def close(self) -> None:
        self.scene.close()


EGL_FROM_PIXELS = 480 * 320  # measured: TinyRenderer is faster below, EGL on llvmpipe above


def renderer_wants_egl(renderer: str, pixels: int) -> bool:
    """``sim.renderer``: auto picks by resolution (docs/performance.md: on llvmpipe,
    320x240 renders in 23 ms with TinyRenderer and 42 ms through EGL, 640x480 in 85 and
    59 ms); egl falls back to TinyRenderer when the plugin cannot load."""
    return renderer == "egl" or (renderer == "auto" and pixels > EGL_FROM_PIXELS)


def deviation_from_line(xy: np.ndarray, start: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Perpendicular distance of each point from the start-goal line."""
    d = goal - start
    n = float(np.hypot(*d))
    if n < 1e-9 or len(xy) == 0:
        return np.hypot(*(xy - start).T) if len(xy) else np.zeros(0)
    return np.abs(d[0] * (xy[:, 1] - start[1]) - d[1] * (xy[:, 0] - start[0])) / n


def speed_ratio(straight_m: float, time_s: float, commanded_speed_m_s: float) -> float:
    """The straight start-goal distance over what the commanded speed covers in the time
    taken: 1.0 is the commanded speed along the line the whole way."""
    return straight_m / (time_s * commanded_speed_m_s) if time_s > 0 and \
        commanded_speed_m_s > 0 else 0.0


def path_ratio(path_length_m: float, straight_m: float) -> float:
    return path_length_m / straight_m if straight_m > 1e-9 else 0.0
