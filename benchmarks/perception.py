"""Perception and planning cost per call, with medians, against a naive reference.

    python benchmarks/perception.py [--json PATH] [--frames N]

- camera: the camera core (foam mode: tracking + replenishing) per 640x480 frame of a
  textured, moving sequence; beside it, in the same process on the same frames, a
  naive reference that detects Shi-Tomasi corners on every frame and tracks them back
  three frames with pyramidal LK (the paper's recipe done plainly: three LK calls per
  frame, its own history). Ratio = ours/naive. The paper-mode core (the same recipe with
  eq. 1) is timed beside them, and the foam core with poses (eq. 1 and the metric depth).
- lidar: the lidar core per 1440-beam scan.
- planner: the planner core per decision (foam, and beside it px4-cp and paper), fed a
  forest's polar scans at 10 Hz and decisions at 30 Hz.
- escape: one wavefront (``services.planner.escape``, every 0.5 s of an escape) out of a
  U in a forest, against a plain full-grid sweep to the same figures, interleaved.

Run it on a quiet machine; the figures are medians over many repetitions and the
camera pair is interleaved frame by frame so that load hits both alike.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import time

import cv2
import numpy as np
from report import report

from foam_common.config import load_config
from foam_common.frames import Pose
from foam_common.messages import Goal, LidarScan, SectorOccupancy, VehicleState
from services.camera.core import CameraCore
from services.lidar.core import LidarCore
from services.planner.core import PlannerCore

W, H = 640, 480


def textured_sequence(n: int, seed: int = 0) -> list[np.ndarray]:
    """A scene of blobs that expands and pans, like flying towards textured clutter."""
    rng = np.random.default_rng(seed)
    big = np.full((H * 2, W * 2), 110, np.uint8)
    for _ in range(1500):
        x, y = rng.integers(0, W * 2), rng.integers(0, H * 2)
        cv2.rectangle(big, (int(x), int(y)), (int(x + rng.integers(4, 30)),
                                             int(y + rng.integers(4, 30))),
                      int(rng.integers(0, 255)), -1)
    big = cv2.GaussianBlur(big, (0, 0), 1.2)
    frames = []
    for k in range(n):
        s = 1.0 + 0.004 * k  # slow zoom (forward flight) and a pan
        m = cv2.getRotationMatrix2D((W, H), 0.0, s)
        m[0, 2] -= W / 2 + 1.5 * k
        m[1, 2] -= H / 2
        frames.append(cv2.warpAffine(big, m, (W, H)))
    return frames


class NaiveCamera:
    """Detect on every frame, then LK back through the past three frames."""

    def __init__(self) -> None:
        self.prev: list[np.ndarray] = []

    def process(self, frame: np.ndarray) -> np.ndarray:
        pts = cv2.goodFeaturesToTrack(frame, 300, 0.01, 8, blockSize=5)
        flow = np.zeros(0)
        if pts is not None and self.prev:
            cur_img, cur = frame, pts
            ok = np.ones(len(pts), bool)
            for img in reversed(self.prev):
                nxt, st, _ = cv2.calcOpticalFlowPyrLK(cur_img, img, cur, None, winSize=(15, 15),
                                                      maxLevel=3)
                ok &= st.reshape(-1) == 1
                cur_img, cur = img, nxt
            flow = np.linalg.norm((pts - cur).reshape(-1, 2), axis=1)[ok] / len(self.prev)
        self.prev = ([*self.prev, frame])[-3:]
        return flow


def bench_camera(frames: list[np.ndarray]) -> dict:
    foam_cfg = load_config(overrides=["camera.mode=foam"], env={})
    paper_cfg = load_config(overrides=["camera.mode=paper"], env={})
    core = CameraCore(foam_cfg.camera, foam_cfg.sectors)
    paper = CameraCore(paper_cfg.camera, paper_cfg.sectors)
    metric = CameraCore(foam_cfg.camera, foam_cfg.sectors)
    # the same without the full-resolution refinement of each track (camera.lk_refine)
    unrefined_cfg = load_config(overrides=["camera.mode=foam", "camera.lk_refine=false"],
                                env={})
    unrefined = CameraCore(unrefined_cfg.camera, unrefined_cfg.sectors)
    # the same with every track searched over the whole pyramid from zero motion (without
    # camera.lk_predict, on by default)
    full_cfg = load_config(overrides=["camera.mode=foam", "camera.lk_predict=false"], env={})
    full_pyramid = CameraCore(full_cfg.camera, full_cfg.sectors)
    naive = NaiveCamera()
    ours_ms, paper_ms, naive_ms, metric_ms, unrefined_ms, full_ms = \
        [], [], [], [], [], []
    for k, f in enumerate(frames):
        t0 = time.perf_counter()
        core.process(f, k * 33_333_333)
        t1 = time.perf_counter()
        naive.process(f)
        t2 = time.perf_counter()
        paper.process(f, k * 33_333_333)
        t3 = time.perf_counter()
        # the same with the vehicle's pose (4.5 m/s forward): eq. 1 and the metric depth
        pose = Pose(k * 33_333_333, np.array([0.15 * k, 0.0, 2.0]), 0.0, 0.0, 0.0)
        metric.process(f, k * 33_333_333, pose=pose)
        t4 = time.perf_counter()
        unrefined.process(f, k * 33_333_333, pose=pose)
        t5 = time.perf_counter()
        full_pyramid.process(f, k * 33_333_333, pose=pose)
        t6 = time.perf_counter()
        if k >= 5:  # warm-up: the tracks and the reference's history fill
            ours_ms.append((t1 - t0) * 1e3)
            naive_ms.append((t2 - t1) * 1e3)
            paper_ms.append((t3 - t2) * 1e3)
            metric_ms.append((t4 - t3) * 1e3)
            unrefined_ms.append((t5 - t4) * 1e3)
            full_ms.append((t6 - t5) * 1e3)
    ours, ref = statistics.median(ours_ms), statistics.median(naive_ms)
    return {"camera_ms_median": round(ours, 3), "camera_naive_ms_median": round(ref, 3),
            "camera_ratio": round(ours / ref, 3),
            "camera_paper_ms_median": round(statistics.median(paper_ms), 3),
            "camera_metric_ms_median": round(statistics.median(metric_ms), 3),
            "camera_metric_ratio": round(statistics.median(metric_ms) / ref, 3),
            "camera_metric_unrefined_ms_median": round(statistics.median(unrefined_ms), 3),
            "camera_metric_full_pyramid_ms_median": round(statistics.median(full_ms), 3)}


def bench_lidar(n: int) -> dict:
    cfg = load_config(env={})
    core = LidarCore(cfg.lidar, cfg.sectors)
    rng = np.random.default_rng(1)
    beams = 1440
    scans = []
    for i in range(32):
        r = rng.uniform(0.5, 30.0, beams).astype(np.float32)
        r[rng.random(beams) < 0.1] = 0.0  # dropouts
        scans.append(LidarScan(i, i, -math.pi, 2 * math.pi / beams, 40.0, r))
    times = []
    for i in range(n):
        t0 = time.perf_counter()
        core.process(scans[i % len(scans)], roll_rad=0.02, pitch_rad=0.1, height_m=2.0)
        times.append((time.perf_counter() - t0) * 1e3)
    return {"lidar_ms_median": round(statistics.median(times), 4)}


def forest_scans(n: int, rng: np.random.Generator) -> list[np.ndarray]:
    """Polar profiles (nearest return per degree) of a 5 m jittered forest, seen from
    places along the course: what the lidar core publishes in flight."""
    gx, gy = np.meshgrid(np.arange(-20, n * SCAN_SPACING_M + 41, 5.0), np.arange(-20, 21, 5.0))
    trees = np.stack([gx.ravel(), gy.ravel()], 1) + rng.uniform(-2.5, 2.5, (gx.size, 2))
    radii = rng.uniform(0.15, 0.4, len(trees))
    bearings = -math.pi + (np.arange(360) + 0.5) * (2 * math.pi / 360)
    d = np.stack([np.cos(bearings), np.sin(bearings)], 1)
    out = []
    for k in range(n):
        c = trees - np.array([k * SCAN_SPACING_M, 0.0])
        along = d @ c.T  # (360, trees)
        perp2 = (c * c).sum(1)[None] - along**2
        hit = (along > 0) & (perp2 < radii[None] ** 2) & ((c * c).sum(1)[None] > 1.0)
        r = np.where(hit, along - np.sqrt(np.maximum(radii[None] ** 2 - perp2, 0)), np.inf)
        out.append(r.min(axis=1).astype(np.float32))
    return out


SPEED_M_S = 7.0
# forest_scans' viewpoints advance this much along x: one scan period (10 Hz) at the speed
SCAN_SPACING_M = SPEED_M_S * 0.1


def bench_planner(n: int, mode: str) -> dict:
    """One decision per state tick, a new scan every third (30 Hz state, 10 Hz lidar),
    flying 7 m/s through a forest; the median is over every decision."""
    cfg = load_config(overrides=[f"planner.mode={mode}"], env={})
    core = PlannerCore(cfg.planner, 9, math.radians(90))
    rng = np.random.default_rng(2)
    t0_ns = 10**10
    state0 = VehicleState(t0_ns, 1, (0.0, 0.0, 2.0), (SPEED_M_S, 0.0, 0.0), 0.0, 0.0, 0.0,
                          0.0, True, "X")
    goal_x = (n // 3 + 40) * SCAN_SPACING_M
    core.set_goal(Goal(t0_ns, 1, (goal_x, 0.0, 2.0), SPEED_M_S, 1.0, (0.0, 0.0, 2.0)), state0)
    scans = forest_scans(n // 3 + 1, rng)  # a straight flight, never looping back
    inf9 = (math.inf,) * 9
    times = []
    for i in range(n):
        t = t0_ns + i * 33_333_333
        scan_ns = t - (i % 3) * 33_333_333
        p = rng.random(9)
        p /= p.sum()
        cam = SectorOccupancy(t, 1, "camera", math.pi / 2, tuple(p), (False,) * 9, (10,) * 9,
                              inf9, inf9)
        lid = SectorOccupancy(scan_ns, 1, "lidar", math.pi / 2, tuple(p[::-1]), (False,) * 9,
                              (0,) * 9, tuple(rng.uniform(1, 20, 9)),
                              tuple(rng.uniform(1, 20, 9)),
                              polar_range_m=scans[i // 3],
                              polar_seen_m=np.full(360, np.inf, np.float32))
        # flying on between scans (a state that jumps a scan's spacing at once is a GPS
        # glitch to the planner's memory, which then takes the trunks for movers)
        x = i / 3 * SCAN_SPACING_M
        state = VehicleState(t, i, (x, 0.0, 2.0), (SPEED_M_S, 0.0, 0.0), 0.0, 0.0, 0.0, 0.0,
                             True, "X")
        t1 = time.perf_counter()
        core.step(t, state, cam, lid)
        times.append((time.perf_counter() - t1) * 1e3)
    key = "planner" if mode == "foam" else f"planner_{mode}"
    return {f"{key}_ms_median": round(statistics.median(times), 4),
            f"{key}_ms_p90": round(float(np.percentile(times, 90)), 4)}


def bench_escape(reps: int) -> dict:
    """The wavefront out of an 8 m U open away from the goal, in a 5 m forest."""
    from services.planner import escape
    from services.planner.memory import DistanceField

    rng = np.random.default_rng(4)
    back = [(4.0, y) for y in np.arange(-4.0, 4.01, 0.1)]
    arms = [(x, s * 4.0) for x in np.arange(-2.0, 4.01, 0.1) for s in (1, -1)]
    gx, gy = np.meshgrid(np.arange(-22.0, 23.0, 5.0), np.arange(-22.0, 23.0, 5.0))
    trunks = np.stack([gx.ravel(), gy.ravel()], 1) + rng.uniform(-2.0, 2.0, (gx.size, 2))
    trunks = trunks[np.abs(trunks).max(axis=1) > 6.0]
    rim = np.stack([np.cos(np.linspace(0, 2 * math.pi, 12)),
                    np.sin(np.linspace(0, 2 * math.pi, 12))], 1) * 0.3
    pts = np.concatenate([np.array(back + arms), (trunks[:, None] + rim[None]).reshape(-1, 2)])
    field = DistanceField(pts, np.zeros(2))
    goal = np.array([30.0, 0.0])
    ours, plain = [], []
    real = escape.relax_8
    try:
        for _ in range(reps):
            for impl, times in ((real, ours), (escape.relax_8_full_grid, plain)):
                escape.relax_8 = impl
                t0 = time.perf_counter()
                course = escape.wavefront_course(field, np.zeros(2), goal, 0.8)
                times.append((time.perf_counter() - t0) * 1e3)
                assert course is not None and abs(course) > math.pi / 2  # out of the U
    finally:
        escape.relax_8 = real
    return {"escape_wavefront_ms_median": round(statistics.median(ours), 3),
            "escape_wavefront_full_grid_ms_median": round(statistics.median(plain), 3),
            "escape_wavefront_ratio": round(statistics.median(ours) / statistics.median(plain),
                                            3)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--json", help="write the figures here")
    p.add_argument("--frames", type=int, default=200)
    p.add_argument("--reps", type=int, default=2000)
    args = p.parse_args()
    cv2.setNumThreads(1)  # one core, as the goals are stated
    out = {**bench_camera(textured_sequence(args.frames)), **bench_lidar(args.reps),
           **bench_planner(args.reps, "foam"),
           **bench_planner(args.reps, "px4-cp"), **bench_planner(args.reps, "paper"),
           **bench_escape(max(args.reps // 100, 5))}
    report(out, args.json, f"{platform.machine()}, {os.cpu_count()} cores, OpenCV "
                           f"{cv2.__version__}, numpy {np.__version__}, cv2 threads 1")


if __name__ == "__main__":
    main()
