"""Record (or check) short episodes' full trajectories, rendered frames and lidar scans.

``python -m tests.golden.record`` writes ``tests/golden/trajectories.json`` from the code
as it is; ``tests/integration/test_golden.py`` flies the same episodes and compares. A
refactoring must leave every planner's flight bit for bit as it was; a deliberate change
of behaviour re-records, and its commit says which flights changed and why.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import platform
import sys
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
FILE = HERE / "trajectories.json"
SPEED_M_S = 4.5  # an episode's speed unless it says another (and then it is recorded)

# (planner, world, seed, seconds[, realism[, speed]]): each planner a few seconds into a
# world where it acts (foam in forest-dense at 10 m/s: where the mover tracker follows
# trunks that come out from behind others)
EPISODES: tuple[tuple[Any, ...], ...] = (
    ("foam", "forest", 3, 5.0),
    ("lidar-only", "forest-dense", 4, 5.0),
    ("camera-only", "forest", 5, 4.0),
    ("paper", "forest", 6, 4.0),
    ("paper-literal", "pole", 1, 4.0),
    ("px4-cp", "forest", 7, 4.0),
    ("ardupilot-bendyruler", "forest", 8, 4.0),
    ("vfh-plus-forest", "forest", 9, 4.0),
    ("oracle", "town", 3, 4.0),
    ("straight", "town", 2, 3.0),
    ("foam", "bugtrap", 1, 9.0),
    ("foam", "glass", 2, 4.0),
    ("foam", "forest-movers", 2, 4.0, "vehicle"),
    ("foam", "forest-dense", 2, 4.0, "ideal", 10.0),
)


def platform_key() -> str:
    """What the numbers depend on beyond the code: CPU and the numeric libraries."""
    from importlib.metadata import version

    import cv2

    cpu = ""
    with contextlib.suppress(OSError, StopIteration):
        cpu = next(line.split(":", 1)[1].strip() for line in
                   Path("/proc/cpuinfo").read_text().splitlines() if line.startswith("model name"))
    return "|".join([platform.machine(), cpu, f"numpy {np.__version__}", f"cv2 {cv2.__version__}",
                     f"pybullet {version('pybullet')}"])


def fly(planner: str, world: str, seed: int, seconds: float, realism: str = "ideal",
        speed_m_s: float = SPEED_M_S) -> dict[str, Any]:
    from sim.episode import Episode
    from sim.evaluation import Task, sensors_used
    from sim.inproc import Pipeline
    from sim.worlds import build_world

    task = Task(world, speed_m_s, planner, seed, overrides=(f"sim.t_max_s={seconds}",
                                                      f"sim.realism={realism}"))
    cfg = task.config()
    camera, lidar = sensors_used(cfg)
    frames, scans, commands = hashlib.sha256(), hashlib.sha256(), hashlib.sha256()

    def tap(key: str, msg: Any) -> None:
        name = type(msg).__name__
        if name == "Image":
            frames.update(msg.data)
        elif name == "LidarScan":
            scans.update(np.asarray(msg.ranges_m, np.float32).tobytes())
        elif name == "VelocityCommand":
            commands.update(np.array([msg.speed_m_s, msg.course_rad, msg.yaw_rad,
                                      msg.altitude_m]).tobytes())

    ep = Episode(build_world(world, seed), cfg, camera=camera, lidar=lidar)
    try:
        result = Pipeline(cfg).run(ep, tap=tap)
        traj = [[s.t_s, s.x_m, s.y_m, s.z_m, s.speed_m_s, s.yaw_rad] for s in ep.trace.samples]
    finally:
        ep.close()
    return {"planner": planner, "world": world, "seed": seed, "seconds": seconds,
            "realism": realism, **({} if speed_m_s == SPEED_M_S else {"speed_m_s": speed_m_s}),
            "outcome": result.outcome, "trajectory": traj, "frames_sha256": frames.hexdigest(),
            "scans_sha256": scans.hexdigest(), "commands_sha256": commands.hexdigest()}


def main() -> int:
    out = {"platform": platform_key(), "episodes": [fly(*e) for e in EPISODES]}
    FILE.write_text(json.dumps(out, indent=None, separators=(",", ":")) + "\n")
    print(f"wrote {FILE} ({FILE.stat().st_size // 1024} KB, {len(EPISODES)} episodes)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
