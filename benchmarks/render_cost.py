"""Where a sim camera frame and a lidar turn go: the figures behind docs/performance.md.

    python benchmarks/render_cost.py [--json PATH]

On forest seed 0 at 320x240 with TinyRenderer: a bare ``getCameraImage`` of the whole
scene, of the ground alone and of the obstacles alone (the others hidden by alpha 0, which
the renderer skips), and of an empty scene; and ``rayTestBatch`` over 920 horizontal beams
with 1, 2 and all threads. Medians of 30.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import pybullet as pb
from report import report

from foam_common.config import load_config
from sim.episode import Episode
from sim.worlds import build_world


def median_ms(fn, n: int = 30) -> float:
    ts = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return round(float(np.median(ts)) * 1e3, 2)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--json")
    args = p.parse_args()
    cfg = load_config(overrides=["sim.camera_resolution=320x240", "sim.renderer=tiny"],
                      env={}).sim
    ep = Episode(build_world("forest", 0), cfg)
    cid, proj = ep.scene.cid, ep.camera.proj
    view = pb.computeViewMatrix([0, 0, 2], [1, 0, 2], [0, 0, 1], physicsClientId=cid)

    def frame() -> None:
        pb.getCameraImage(320, 240, view, proj, renderer=pb.ER_TINY_RENDERER,
                          flags=pb.ER_NO_SEGMENTATION_MASK, shadow=0, physicsClientId=cid)

    bodies = [pb.getBodyUniqueId(i, physicsClientId=cid)
              for i in range(pb.getNumBodies(physicsClientId=cid))]
    ground = ep.scene.ground_id

    def show(which) -> None:
        for b in bodies:
            pb.changeVisualShape(b, -1, rgbaColor=[1, 1, 1, 1 if which(b) else 0],
                                 physicsClientId=cid)

    out = {"render_ms_whole": median_ms(frame)}
    show(lambda b: b == ground)
    out["render_ms_ground_only"] = median_ms(frame)
    show(lambda b: b != ground)
    out["render_ms_obstacles_only"] = median_ms(frame)
    show(lambda b: False)
    out["render_ms_empty"] = median_ms(frame)
    out["camera_render_ms_with_postprocessing"] = None
    show(lambda b: True)
    out["camera_render_ms_with_postprocessing"] = median_ms(lambda: ep.camera.render(ep.quad))
    a = np.linspace(0, 2 * np.pi, 920, endpoint=False)
    frm = np.tile([0.0, 0.0, 2.0], (920, 1))
    to = (frm + 40 * np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], 1)).tolist()
    frm_l = frm.tolist()
    for threads in (1, 2, 0):
        out[f"ray_batch_920_ms_threads_{threads}"] = median_ms(
            lambda t=threads: pb.rayTestBatch(frm_l, to, numThreads=t, physicsClientId=cid))
    ep.close()
    report(out, args.json)


if __name__ == "__main__":
    main()
