"""Simulator speed: real-time factor in lockstep with a scripted controller.

    python benchmarks/simulator.py [--json PATH] [--seconds S]

On the forest world, camera at 30 Hz + lidar (920 beams) at 10 Hz + physics at 240 Hz,
flown by a scripted weave (no perception, so the figure is the sim's own cost):
``rtf_320x240`` and ``rtf_640x480``, ``rtf_no_camera`` (no rendering: the path of
planners that do not read the camera); also the median cost per camera frame and per
lidar turn, and which renderer ran. ``rtf_ideal`` / ``rtf_vehicle``: the episode's own loop
(sensors, the state the planner gets, physics) hovering and yawing in the forest, in the
ideal world and in the realism profile, interleaved; ``realism_rtf_ratio`` is vehicle over
ideal (the profile's cost: blur and rolling shutter per frame, a lidar beam cast per
physics step, the estimate, the wind).
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

from report import report

from foam_common.config import load_config
from foam_common.messages import VelocityCommand
from sim.episode import Episode
from sim.worlds import build_world


def run(resolution: str, seconds: float, camera: bool = True, renderer: str = "auto") -> dict:
    cfg = load_config(overrides=[f"sim.camera_resolution={resolution}", "sim.t_max_s=1000",
                                 f"sim.renderer={renderer}"], env={})
    ep = Episode(build_world("forest", 0), cfg, camera=camera)
    cfg = cfg.sim
    cam_ms, lidar_ms, physics_ms = [], [], []
    try:
        t0 = time.perf_counter()
        for k in range(int(seconds * cfg.control_hz)):
            a = time.perf_counter()
            due_cam = camera and ep.time_ns >= ep._next_camera_ns
            due_lidar = ep.time_ns >= ep._next_lidar_ns
            # time the two sensors apart: render, then cast
            if due_cam:
                ep.lidar_on = False
                ep.sensors()
                b = time.perf_counter()
                cam_ms.append((b - a) * 1e3)
                ep.lidar_on = True
                a = b
            if due_lidar:
                ep.camera_on = False
                ep.sensors()
                lidar_ms.append((time.perf_counter() - a) * 1e3)
                ep.camera_on = True
            course = 0.3 * math.sin(k / 20)
            ep.apply(VelocityCommand(ep.time_ns, k, ep.time_ns, 3.0, course, course, 2.0, False))
            a = time.perf_counter()
            for _ in range(ep.substeps):  # physics only: a weave may touch a tree, fly on
                ep.quad.step()
            physics_ms.append((time.perf_counter() - a) * 1e3 / ep.substeps)
            ep.tick += 1
            ep.time_ns = ep.tick * ep.control_ns
        wall = time.perf_counter() - t0
        renderer = ep.scene.renderer_name
    finally:
        ep.close()
    if not camera:  # what lidar-only planners and the baselines pay
        return {"rtf_no_camera": round(seconds / wall, 3)}
    return {f"rtf_{resolution}": round(seconds / wall, 3),
            f"camera_frame_ms_median_{resolution}": round(statistics.median(cam_ms), 2),
            "lidar_turn_ms_median": round(statistics.median(lidar_ms), 2),
            "physics_step_ms_median": round(statistics.median(physics_ms), 3),
            f"renderer_{resolution}": renderer}


def profile_loop(realism: str, seconds: float) -> float:
    """Simulated over wall seconds of the whole loop, hovering and yawing (no contact)."""
    cfg = load_config(overrides=[f"sim.realism={realism}", "sim.t_max_s=1000"], env={})
    ep = Episode(build_world("forest", 0), cfg)
    try:
        t0 = time.perf_counter()
        for k in range(int(seconds * cfg.sim.control_hz)):
            ep.sensors()
            ep.state()
            yaw = 0.8 * math.sin(k / 15)
            ep.apply(VelocityCommand(ep.time_ns, k, ep.time_ns, 0.0, yaw, yaw, 2.0, False))
            if ep.advance():
                break
        return ep.time_ns / 1e9 / (time.perf_counter() - t0)
    finally:
        ep.close()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--json", help="write the figures here")
    p.add_argument("--seconds", type=float, default=20.0, help="sim seconds per resolution")
    p.add_argument("--renderer", default="auto", choices=["auto", "tiny", "egl"],
                   help="sim.renderer (auto: TinyRenderer up to 480x320, EGL above)")
    args = p.parse_args()
    out: dict = {}
    for res in ("320x240", "640x480"):
        out.update(run(res, args.seconds, renderer=args.renderer))
    out.update(run("320x240", args.seconds, camera=False))
    rtf: dict[str, list[float]] = {"ideal": [], "vehicle": []}
    for _ in range(3):  # interleaved: the machine's load falls on both alike
        for realism in rtf:
            rtf[realism].append(profile_loop(realism, args.seconds / 2))
    for realism, values in rtf.items():
        out[f"rtf_{realism}"] = round(statistics.median(values), 3)
    out["realism_rtf_ratio"] = round(out["rtf_vehicle"] / out["rtf_ideal"], 3)
    report(out, args.json)


if __name__ == "__main__":
    main()
