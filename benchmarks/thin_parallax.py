"""Does the camera measure a thin limb's parallax as it measures a trunk's?

    .venv/bin/python benchmarks/thin_parallax.py [--json PATH] [--flight WORLD:SEED]
                                                 [SECTION.FIELD=VALUE ...]

Every camera frame, each consistent feature tracked over the full ``depth_frames`` is cast
as a pybullet ray from the camera's true pose along its bearing (the sim's truth: with the
realism profile's state estimate the camera's own poses are off); where the ray meets an
obstacle or the ground 1.5-9 m away, the parallax that true point has between the two
frames (the angle the two true camera positions subtend at it) is set against the parallax
the camera measured (the angle between the feature's two rays). Reported per surface
(ground, trunk, limb by distance) as medians and deciles of measured / true (a ratio below
1 ranges the feature too far), and how far the limb (the one hit, in a flight) was when the
camera first had an obstacle feature on it.

Without ``--flight``: the vehicle flies straight at 3 m/s, level, towards a limb crossing
its way 12 m ahead, 0.25 m above it, with two trunks beside the way, until it hits it; for
the limb 0.16 m thick (the ``forest-limbs`` limb) and 0.4 m thick, in ``--limb-texture``
(bark). With ``--flight``: a
``foam`` flight at 4.5 m/s through that world and seed (accelerating, turning, braking).
"""

from __future__ import annotations

import argparse
import math
from collections import deque
from typing import Any

import numpy as np
import pybullet as pb
from report import report

import services.camera.core as camera_core
from foam_common.config import load_config, planner_preset
from foam_common.frames import Pose, pose_at
from foam_common.messages import SectorOccupancy, VehicleState, VelocityCommand
from services.camera.core import CameraCore, perceive_image
from sim.episode import Episode
from sim.inproc import Pipeline
from sim.worlds import Cylinder, Limb, World, build_world

RANGE_M = (1.5, 9.0)
# the rays pass through the vehicle's own body (in a collision group of its own): a frame
# handed over late was taken from where that body is by now
OWN_BODY_GROUP = 4
NOT_OWN_BODY = 0xFFFF & ~OWN_BODY_GROUP
TRUTH_HELD = 120  # ticks of the truth held (4 s at 30 Hz): a late frame's oldest is older


class Parallax:
    """Measured / true parallax of each feature the camera core just triangulated."""

    def __init__(self, ep: Episode, core: CameraCore, cfg: Any) -> None:
        self.ep, self.core, self.frames = ep, core, cfg.camera.depth_frames
        self.ratios: dict[str, list[float]] = {}
        # per limb, the farthest it was when one of its features was an obstacle
        self.limb_obstacle_at_m: dict[str, float] = {}
        self._seen: dict = {}
        # the truth, not the estimate the camera had: with the realism profile's state
        # estimate the rays are cast from where the camera really was
        self._truth: deque[VehicleState] = deque(maxlen=TRUTH_HELD)
        # per frame the core holds (its oldest first), its stamp
        self._frame_stamps: deque[int] = deque(
            maxlen=max(cfg.camera.flow_frames, cfg.camera.depth_frames) + 1)
        self._mount_m = cfg.camera.mount_forward_m
        self._original = camera_core.feature_depths

        def keep_cameras(*args, **kw):  # how many frames back each feature was first seen
            self._seen.update(age=kw.get("old_group"))
            return self._original(*args, **kw)

        camera_core.feature_depths = keep_cameras
        # (it still collides with everything: the pairs test each other's group and mask)
        pb.setCollisionFilterGroupMask(ep.quad.body, -1, OWN_BODY_GROUP, 0xFFFF,
                                       physicsClientId=ep.scene.cid)

    def close(self) -> None:
        camera_core.feature_depths = self._original

    def note_truth(self, state: VehicleState) -> None:
        """The truth at a tick (once a tick: a later note of the same tick is skipped)."""
        if not self._truth or self._truth[-1].stamp_ns != state.stamp_ns:
            self._truth.append(state)

    def _true_at(self, stamp_ns: int) -> Pose:
        """The camera's true pose at ``stamp_ns``."""
        return pose_at(self._truth, stamp_ns).ahead(self._mount_m)

    def frame(self, stamp_ns: int) -> None:
        """After the core took the frame stamped ``stamp_ns``."""
        self._frame_stamps.append(stamp_ns)
        fd = self.core.last_depth
        if fd is None or not len(fd.metric) or "age" not in self._seen or not self._truth:
            return
        age = self._seen["age"]
        if len(self._frame_stamps) <= int(age.max(initial=0)):
            return
        now = self._true_at(stamp_ns)
        c1 = now.position_enu_m
        back = {int(a): self._true_at(self._frame_stamps[-1 - a]).position_enu_m
                for a in np.unique(age)}
        c_old = np.array([back[int(a)] for a in age])
        az = fd.bearing_rad + now.yaw_rad
        d = np.stack([np.cos(fd.elevation_rad) * np.cos(az),
                      np.cos(fd.elevation_rad) * np.sin(az), np.sin(fd.elevation_rad)], axis=1)
        hits = pb.rayTestBatch([list(c1 + 0.05 * x) for x in d], [list(c1 + 30.0 * x) for x in d],
                               collisionFilterMask=NOT_OWN_BODY, physicsClientId=self.ep.scene.cid)
        for i, h in enumerate(hits):
            if h[0] < 0:
                continue
            x = np.array(h[3])
            r = float(np.linalg.norm(x - c1))
            name = self.ep.scene.obstacle_ids.get(h[0], "ground")
            if fd.obstacle[i] and name.startswith("limb"):
                self.limb_obstacle_at_m[name] = max(self.limb_obstacle_at_m.get(name, 0.0), r)
            if not fd.consistent[i] or age[i] < self.frames:
                continue
            u, v = x - c_old[i], x - c1
            true = math.acos(float(np.clip(u @ v / np.linalg.norm(u) / np.linalg.norm(v),
                                           -1.0, 1.0)))
            if not RANGE_M[0] <= r <= RANGE_M[1] or true < 0.005:
                continue
            kind = name.split()[0]
            kind = {"cylinder": "trunk"}.get(kind, kind)
            if kind == "limb":
                kind = f"limb at {min(int(r / 2) * 2, 8)}-{min(int(r / 2) * 2, 8) + 2} m"
            self.ratios.setdefault(kind, []).append(float(fd.parallax_rad[i]) / true)

    def summary(self, limb: str = "limb 0") -> dict:
        """The ratios per surface, and how far ``limb`` was when the camera first had an
        obstacle on it (0: never)."""
        out: dict = {k: {"features": len(v), "median": round(float(np.median(v)), 2),
                         "p10": round(float(np.percentile(v, 10)), 2),
                         "p90": round(float(np.percentile(v, 90)), 2)}
                     for k, v in sorted(self.ratios.items())}
        out["limb_first_obstacle_at_m"] = round(self.limb_obstacle_at_m.get(limb, 0.0), 2)
        return out


def straight(overrides: list[str], limb_radius_m: float, texture: str) -> dict:
    cfg = load_config(overrides=overrides, env={})
    world = World("thin-limb", 0, (0.0, 0.0), 0.0, (100.0, 0.0), 2.0,
                  cylinders=(Cylinder(14.0, 3.0, 0.3, 6.0), Cylinder(16.0, -2.5, 0.3, 6.0)),
                  limbs=(Limb(12.0, 2.0, 2.25, -math.pi / 2, 4.0, limb_radius_m,
                              texture),))
    ep = Episode(world, cfg)
    core = CameraCore(cfg.camera, cfg.sectors)
    measure = Parallax(ep, core, cfg)
    states: list = []
    try:
        while True:
            image, _ = ep.sensors()
            state = ep.state()
            measure.note_truth(ep.truth())
            if image is not None and perceive_image(core, image, tuple(states[-2:])):
                measure.frame(image.stamp_ns)
            states.append(state)
            ep.apply(VelocityCommand(ep.time_ns, 1, ep.time_ns, 3.0, 0.0, 0.0, 2.0, False))
            if ep.advance():
                return measure.summary()
    finally:
        measure.close()
        ep.close()


def flight(overrides: list[str], world_name: str, seed: int) -> dict:
    cfg = load_config(overrides=[*planner_preset("foam"), *overrides, "sim.speed_m_s=4.5"],
                      env={})
    ep = Episode(build_world(world_name, seed), cfg)
    pipe = Pipeline(cfg)
    measure = Parallax(ep, pipe.camera, cfg)

    def tap(_key: str, msg: Any) -> None:
        measure.note_truth(ep.truth())  # the tick's first message: before its frame's
        if isinstance(msg, SectorOccupancy) and msg.source == "camera":
            measure.frame(msg.stamp_ns)

    try:
        r = pipe.run(ep, tap=tap)
        hit = r.collided_with if r.collided_with.startswith("limb") else ""
        return {"outcome": r.outcome, "collided_with": r.collided_with, **measure.summary(hit)}
    finally:
        measure.close()
        ep.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json")
    ap.add_argument("--flight", help="WORLD:SEED, e.g. forest-limbs:1000")
    ap.add_argument("--limb-texture", default="bark",
                    help="the straight flight's limb: bark (as in forest-limbs), stripes, brick")
    ap.add_argument("overrides", nargs="*", help="SECTION.FIELD=VALUE")
    args = ap.parse_args()
    figures: dict = {"overrides": args.overrides}
    if args.flight:
        world_name, seed = args.flight.split(":")
        figures["flight"] = args.flight
        figures["measured_over_true_parallax"] = flight(args.overrides, world_name, int(seed))
    else:
        figures["measured_over_true_parallax"] = {
            f"limb {2 * r:.2f} m thick": straight(args.overrides, r, args.limb_texture)
            for r in (0.08, 0.2)}
        figures["limb_texture"] = args.limb_texture
    report(figures, args.json)


if __name__ == "__main__":
    main()
