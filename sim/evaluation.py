"""Many seeded episodes in lockstep with the cores in-process, in parallel, resumable."""

from __future__ import annotations

import json
import math
import multiprocessing as mp
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from foam_common.config import load_config, planner_preset

TRAJECTORY_EVERY = 3  # keep every 3rd sample (10 Hz) for pictures


@dataclass(frozen=True)
class Task:
    world: str
    speed_m_s: float
    planner: str
    seed: int
    overrides: tuple[str, ...] = ()

    @property
    def key(self) -> str:
        return f"{self.world}|{self.speed_m_s:g}|{self.planner}|{self.seed}"


def run_task(task: Task) -> dict:
    """One episode; a plain dict so it crosses process boundaries and lands in JSON."""
    from sim.episode import Episode
    from sim.inproc import Pipeline
    from sim.worlds import build_world

    cfg = load_config(overrides=[*planner_preset(task.planner), *task.overrides,
                                 f"sim.speed_m_s={task.speed_m_s}",
                                 f"sim.world_seed={task.seed}"], env={})
    # a planner that ignores the camera need not pay for rendering it
    uses_camera = cfg.planner.mode != "straight" and cfg.planner.w_camera > 0
    uses_lidar = cfg.planner.mode != "straight" and cfg.planner.w_lidar > 0
    ep = Episode(build_world(task.world, task.seed), cfg.sim, camera=uses_camera,
                 lidar=uses_lidar)
    try:
        r = Pipeline(cfg).run(ep)
        traj = [[round(s.x_m, 2), round(s.y_m, 2)] for s in ep.trace.samples[::TRAJECTORY_EVERY]]
    finally:
        ep.close()
    out = {"world": task.world, "speed_m_s": task.speed_m_s, "planner": task.planner,
           "seed": task.seed, "key": task.key}
    for k, v in r.__dict__.items():
        if k in ("stamp_ns", "seq"):
            continue
        out[k] = v if not (isinstance(v, float) and math.isinf(v)) else None
    out["trajectory"] = traj
    return out


def run_all(tasks: Sequence[Task], out_file: Path, workers: int,
            on_done: Callable[[dict, int, int], None] | None = None) -> list[dict]:
    """Run what ``out_file`` does not hold yet; append each episode as a JSON line."""
    done = load_episodes(out_file)
    have = {e["key"] for e in done}
    todo = [t for t in tasks if t.key not in have]
    total = len(tasks)
    with out_file.open("a") as f:
        if workers <= 1:
            results: Iterable[dict] = map(run_task, todo)
            pool = None
        else:
            pool = mp.get_context("spawn").Pool(workers, maxtasksperchild=20)
            results = pool.imap_unordered(run_task, todo)
        try:
            for r in results:
                f.write(json.dumps(r) + "\n")
                f.flush()
                done.append(r)
                if on_done:
                    on_done(r, len(done), total)
        finally:
            if pool is not None:
                pool.terminate()
                pool.join()
    wanted = {t.key for t in tasks}
    return [e for e in done if e["key"] in wanted]


def load_episodes(path: Path) -> list[dict]:
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except ValueError:  # a line cut short by an interrupted run: redo that episode
            continue
    return out
