# ruff: noqa: E501, E701, E702
"""How good is the metric camera's depth? Fly `foam` (lidar only, so the camera does not
steer) and compare each metric feature's range with pybullet's ray along the same bearing.

    .venv/bin/python benchmarks/camera_depth.py forest 1000 4.5 [SECTION.FIELD=VALUE ...]

Prints the relative range error by true range (truth at a trunk's silhouette is itself
uncertain: a pixel's ray may graze past the trunk the feature sits on).
"""
import sys
from collections import deque

import numpy as np
import pybullet as pb

from foam_common.config import load_config, planner_preset
from services.camera.core import perceive_image
from services.lidar.core import perceive_scan
from sim.episode import Episode
from sim.inproc import Pipeline
from sim.worlds import build_world

world_name, seed, speed = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
extra = sys.argv[4:]
cfg = load_config(overrides=[*planner_preset("foam"), f"sim.world={world_name}",
                             f"sim.speed_m_s={speed}", f"sim.world_seed={seed}", *extra], env={})
world = build_world(world_name, seed)
ep = Episode(world, cfg.sim, hfov_deg=cfg.camera.hfov_deg)
pipe = Pipeline(cfg); states = deque(maxlen=2); pipe.planner.set_goal(ep.goal(), None)
rows = []
while True:
    image, scan = ep.sensors()
    if image is not None:
        pipe.camera_occ = perceive_image(pipe.camera, image, tuple(states))
        fd = pipe.camera.last_depth
        if fd is not None and fd.metric.any() and ep.tick % 3 == 0:
            q = ep.quad
            eye = q.pos + q.R[:, 0] * q.p.camera_offset_m
            idx = np.flatnonzero(fd.metric)
            d = np.stack([np.cos(fd.elevation_rad[idx]) * np.cos(fd.bearing_rad[idx] + q.yaw),
                          np.cos(fd.elevation_rad[idx]) * np.sin(fd.bearing_rad[idx] + q.yaw),
                          np.sin(fd.elevation_rad[idx])], 1)
            hits = pb.rayTestBatch((eye + 0.05 * d).tolist(), (eye + 60 * d).tolist(), physicsClientId=ep.scene.cid)
            true = np.array([0.05 + h[2] * 59.95 if h[0] >= 0 else np.inf for h in hits])
            for j, i in enumerate(idx):
                rows.append((fd.range_m[i], true[j], fd.rel_error[i], fd.obstacle[i], fd.elevation_rad[i], fd.bearing_rad[i], ep.tick))
    if scan is not None:
        pipe.lidar_occ = perceive_scan(pipe.lidar, scan, tuple(states))
    st = ep.state()
    out = pipe.planner.step(st.stamp_ns, st, None, pipe.lidar_occ)
    ep.apply(out.command, 0.0); states.append(st)
    if ep.advance(): break
a = np.array(rows, dtype=float)
fin = np.isfinite(a[:, 1])
rel = (a[fin, 0] - a[fin, 1]) / a[fin, 1]
print("n", len(a), "finite truth", fin.mean())
print("rel err p10/50/90: {:.3f} {:.3f} {:.3f}; |rel| p50 {:.3f} p90 {:.3f}".format(*np.percentile(rel, [10, 50, 90]), *np.percentile(abs(rel), [50, 90])))
print(f"predicted rel p50 {np.median(a[fin, 2]):.3f}")
for lo, hi in [(0, 3), (3, 6), (6, 10), (10, 20), (20, 60)]:
    m = (a[fin, 1] >= lo) & (a[fin, 1] < hi)
    if m.any(): print(f"true {lo}-{hi} m: n {m.sum()} rel p50 {np.median(rel[m]):+.3f} |rel| p90 {np.percentile(abs(rel[m]),90):.3f}")
ob = a[fin, 3] > 0
print(f"obstacle features rel p50 {np.median(rel[ob]):+.3f} |rel| p90 {np.percentile(abs(rel[ob]), 90):.3f}")
