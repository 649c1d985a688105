"""Does the camera measure a thin limb's parallax as it measures a trunk's?

    .venv/bin/python benchmarks/thin_parallax.py [--json PATH] [SECTION.FIELD=VALUE ...]

The vehicle flies straight at 3 m/s, level, towards a limb crossing its way 12 m ahead,
0.25 m above it, with two trunks beside the way, until it hits the limb. Every camera
frame, each consistent feature tracked over the full ``depth_frames`` is cast as a
pybullet ray from the camera's pose along its bearing; where the ray meets an obstacle or
the ground 1.5-9 m away, the parallax that true point has between the frames
(the angle it subtends from the two camera positions) is set against the parallax the
camera measured (``sqrt(2) sigma / rel_error``). Reported per surface (ground, trunk,
limb) as medians and deciles of measured / true, for the limb 0.16 m thick (the
``forest-limbs`` limb) and 0.4 m thick. A ratio below 1 ranges the feature too far: a
tracking window wider than the limb lands between its motion and the background's.
"""

from __future__ import annotations

import argparse
import math

import numpy as np
import pybullet as pb
from report import report

import services.camera.core as camera_core
from foam_common.config import load_config
from foam_common.messages import VelocityCommand
from foam_common.sectors import focal_px
from services.camera.core import CameraCore, perceive_image
from sim.episode import Episode
from sim.worlds import Cylinder, Limb, World

SPEED_M_S = 3.0
RANGE_M = (1.5, 9.0)


def ratios(overrides: list[str], limb_radius_m: float) -> dict:
    cfg = load_config(overrides=overrides, env={})
    world = World("thin-limb", 0, (0.0, 0.0), 0.0, (100.0, 0.0), 2.0,
                  cylinders=(Cylinder(14.0, 3.0, 0.3, 6.0), Cylinder(16.0, -2.5, 0.3, 6.0)),
                  limbs=(Limb(12.0, 2.0, 2.25, -math.pi / 2, 4.0, limb_radius_m),))
    ep = Episode(world, cfg.sim)
    core = CameraCore(cfg.camera, cfg.sectors)
    width_px = int(cfg.sim.camera_resolution.split("x")[0])
    sigma = math.sqrt(2) * cfg.camera.feature_noise_px / focal_px(width_px, core.hfov)
    seen: dict = {}
    original = camera_core.feature_depths

    def keep_old_positions(*args, **kw):  # the cameras each feature was first seen from
        seen.update(c_old=args[5].copy(), c_now=np.array(args[3].position_enu_m),
                    age=kw.get("old_group"))
        return original(*args, **kw)

    camera_core.feature_depths = keep_old_positions
    out: dict[str, list[float]] = {}
    states: list = []
    try:
        while True:
            image, _ = ep.sensors()
            state = ep.state()
            if image is not None and perceive_image(core, image, tuple(states[-2:])) and \
                    core.last_depth is not None and len(core.last_depth.metric):
                fd, c1 = core.last_depth, seen["c_now"]
                az = fd.bearing_rad + state.yaw_rad
                d = np.stack([np.cos(fd.elevation_rad) * np.cos(az),
                              np.cos(fd.elevation_rad) * np.sin(az),
                              np.sin(fd.elevation_rad)], axis=1)
                hits = pb.rayTestBatch([list(c1 + 0.05 * x) for x in d],
                                       [list(c1 + 30.0 * x) for x in d],
                                       physicsClientId=ep.scene.cid)
                for i, h in enumerate(hits):
                    if h[0] < 0 or not fd.consistent[i] or \
                            seen["age"][i] < cfg.camera.depth_frames:
                        continue
                    x = np.array(h[3])
                    if not RANGE_M[0] <= np.linalg.norm(x - c1) <= RANGE_M[1]:
                        continue
                    u, v = x - seen["c_old"][i], x - c1
                    true = math.acos(float(np.clip(
                        u @ v / np.linalg.norm(u) / np.linalg.norm(v), -1.0, 1.0)))
                    if true < 0.005:
                        continue
                    kind = ep.scene.obstacle_ids.get(h[0], "ground").split()[0]
                    kind = {"cylinder": "trunk"}.get(kind, kind)
                    if kind == "limb":
                        kind = f"limb at {min(int(np.linalg.norm(x - c1) / 2) * 2, 8)} m"
                    out.setdefault(kind, []).append(sigma / fd.rel_error[i] / true)
            states.append(state)
            ep.apply(VelocityCommand(ep.time_ns, 1, ep.time_ns, SPEED_M_S, 0.0, 0.0, 2.0,
                                     False))
            if ep.advance():
                break
    finally:
        camera_core.feature_depths = original
        ep.close()
    return {k: {"features": len(v), "median": round(float(np.median(v)), 2),
                "p10": round(float(np.percentile(v, 10)), 2),
                "p90": round(float(np.percentile(v, 90)), 2)} for k, v in sorted(out.items())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json")
    ap.add_argument("overrides", nargs="*", help="SECTION.FIELD=VALUE")
    args = ap.parse_args()
    figures = {"overrides": args.overrides,
               "measured_over_true_parallax": {
                   f"limb {2 * r:.2f} m thick": ratios(args.overrides, r) for r in (0.08, 0.2)}}
    report(figures, args.json)


if __name__ == "__main__":
    main()
