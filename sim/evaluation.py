"""Many seeded episodes in lockstep, in parallel, resumable: the cores in-process
(``inproc``, the fast default) or the real services over Zenoh (``zenoh``)."""

from __future__ import annotations

import json
import logging
import math
import multiprocessing as mp
import os
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from foam_common.config import FoamConfig, load_config, planner_preset

log = logging.getLogger(__name__)

TRAJECTORY_EVERY = 3  # keep every 3rd sample (10 Hz) for pictures


@dataclass(frozen=True)
class Task:
    world: str
    speed_m_s: float
    planner: str
    seed: int
    overrides: tuple[str, ...] = ()
    transport: str = "inproc"
    record: str = ""  # "", "failures" or "all": an MCAP per (failed) episode in record_dir
    record_dir: str = ""
    vehicles: int = 1

    @property
    def key(self) -> str:
        fleet = f"|x{self.vehicles}" if self.vehicles > 1 else ""
        return f"{self.world}|{self.speed_m_s:g}|{self.planner}|{self.seed}{fleet}"

    @property
    def recording(self) -> Path:
        name = f"{Path(self.world).stem}-{self.speed_m_s:g}-{self.planner}-{self.seed}.mcap"
        return Path(self.record_dir) / name

    def config(self, vehicle_id: str | None = None) -> FoamConfig:
        vid = [f"vehicle_id={vehicle_id}"] if vehicle_id else []
        return load_config(overrides=[*self.all_overrides(), *vid], env={})

    def all_overrides(self) -> list[str]:
        return [*planner_preset(self.planner), *self.overrides, f"sim.world={self.world}",
                f"sim.speed_m_s={self.speed_m_s}", f"sim.world_seed={self.seed}"]


def sensors_used(cfg: FoamConfig) -> tuple[bool, bool]:
    """(camera, lidar): a planner that ignores a sensor need not pay for simulating it."""
    active = cfg.planner.mode not in ("straight", "oracle")
    return active and cfg.planner.w_camera > 0, active and cfg.planner.w_lidar > 0


class EpisodeError(RuntimeError):
    """An episode that raised: which one, and what (the episodes before it are kept)."""


def plain(result: dict) -> dict:
    """A result as JSON keeps it: no stamps, an infinity as None."""
    return {k: None if isinstance(v, float) and math.isinf(v) else v
            for k, v in result.items() if k not in ("stamp_ns", "seq")}


def run_task(task: Task) -> dict:
    """One episode; a plain dict so it crosses process boundaries and lands in JSON."""
    try:
        if task.vehicles > 1:
            if task.transport != "inproc" or task.record:
                raise ValueError("a fleet is evaluated in-process, without recordings")
            r, xy, tracks = _run_fleet_inproc(task)
        elif task.transport == "zenoh":
            r, xy = _run_over_zenoh(task)
        else:
            r, xy = _run_inproc(task)
    except Exception as exc:  # a planner's or the sim's fault: name the episode
        log.debug("episode %s failed", task.key, exc_info=True)
        raise EpisodeError(f"{task.world} seed {task.seed}, {task.planner} at "
                           f"{task.speed_m_s:g} m/s: {type(exc).__name__}: {exc}") from None
    out = {"world": task.world, "speed_m_s": task.speed_m_s, "planner": task.planner,
           "seed": task.seed, "key": task.key, "transport": task.transport, **plain(r)}
    out["trajectory"] = [[round(x, 2), round(y, 2)] for x, y in xy[::TRAJECTORY_EVERY]]
    if task.vehicles > 1:
        out["fleet"] = task.vehicles
        out["trajectories"] = [[[round(x, 2), round(y, 2)] for x, y in t[::TRAJECTORY_EVERY]]
                               for t in tracks]
    if task.record:
        keep = task.record == "all" or out["outcome"] != "success"
        if keep and task.recording.exists():
            out["recording"] = task.recording.name
        else:
            task.recording.unlink(missing_ok=True)
    return out


def _run_inproc(task: Task) -> tuple[dict, list[tuple[float, float]]]:
    from sim.episode import Episode
    from sim.inproc import Pipeline
    from sim.worlds import build_world

    cfg = task.config()
    camera, lidar = sensors_used(cfg)
    ep = Episode(build_world(task.world, task.seed), cfg, camera=camera, lidar=lidar)
    recording = None
    if task.record:
        from services.recorder.view import EpisodeRecording

        recording = EpisodeRecording(str(task.recording), cfg.vehicle_id,
                                     cfg.sectors.hfov_rad, cfg.record.jpeg_quality,
                                     cfg.record.chunk_kb)
    try:
        r = Pipeline(cfg).run(ep, tap=recording.tap if recording else None)
        return dict(r.__dict__), [(s.x_m, s.y_m) for s in ep.trace.samples]
    finally:
        ep.close()
        if recording is not None:
            recording.close()


def _run_fleet_inproc(task: Task) -> tuple[dict, list, list]:
    from foam_common.keys import vehicle_ids
    from sim.fleet import Fleet
    from sim.inproc import Pipeline, run_fleet
    from sim.worlds import build_world

    configs = [task.config(vid) for vid in vehicle_ids(task.vehicles)]
    camera, lidar = sensors_used(configs[0])
    fleet = Fleet(build_world(task.world, task.seed), configs, camera=camera, lidar=lidar)
    try:
        run_fleet(fleet, [Pipeline(c) for c in configs])
        summary = fleet.summary()
        summary["vehicles"] = [plain(r) for r in summary["vehicles"]]
        tracks = [[(s.x_m, s.y_m) for s in ep.trace.samples] for ep in fleet.episodes]
        return summary, tracks[0], tracks
    finally:
        fleet.close()


def _run_over_zenoh(task: Task) -> tuple[dict, list[tuple[float, float]]]:
    """The real services as processes on their own embedded router, the sim in lockstep:
    the same episode as inproc, through the bus (slower; for fidelity)."""
    import signal
    import subprocess
    import tempfile

    from foam_common.bus import free_endpoint, open_session, router_config
    from foam_common.manifests import console_script

    cfg = task.config()
    camera, lidar = sensors_used(cfg)
    endpoint = free_endpoint()
    router = open_session(router_config([endpoint]))
    env = {**os.environ, "FOAM_ZENOH_MODE": "client", "FOAM_ZENOH_CONNECT": endpoint}
    sets = [a for o in task.all_overrides() for a in ("--set", o)]
    names = [n for n, on in (("record", bool(task.record)), ("camera", camera), ("lidar", lidar),
                              ("planner", True)) if on]
    record = ["--out", str(task.recording)]
    procs = [subprocess.Popen([*console_script(n), *sets, "--log-level", "WARNING",
                               *(record if n == "record" else [])],
                              env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
             for n in names]
    try:
        with tempfile.TemporaryDirectory(prefix="foam-eval-") as tmp:
            out = Path(tmp) / "result.json"
            sim = subprocess.run([*console_script("sim"), *sets, "--exit-after",
                                  "--result-json", str(out), "--log-level", "WARNING"],
                                 env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                 text=True, timeout=cfg.sim.t_max_s * 20 + 120)
            if not out.exists():
                raise RuntimeError(f"{task.key}: the sim ended without a result "
                                   f"(status {sim.returncode}): {sim.stderr[-500:]}")
            record = json.loads(out.read_text())
    finally:
        for p in procs:
            p.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
        router.close()
    return record["result"], [(row[1], row[2]) for row in record["trajectory"]]


EXECUTORS = ("local", "ray")


def make_pool(executor: str, workers: int, address: str | None = None):
    """A process pool with ``imap_unordered``: this machine's (spawned processes), or Ray's
    (``ray.util.multiprocessing``: a local Ray instance, or the cluster at ``address`` /
    ``RAY_ADDRESS``; each task is one episode, its seed in the task, so the results do not
    depend on where it ran)."""
    if executor == "local":
        return mp.get_context("spawn").Pool(workers, maxtasksperchild=20)
    if executor != "ray":
        raise ValueError(f"executor {executor!r}: one of {', '.join(EXECUTORS)}")
    try:
        import ray
        from ray.util.multiprocessing import Pool as RayPool
    except ImportError:
        raise SystemExit("foam evaluate --executor ray needs Ray: pip install 'foam[cluster]'"
                         ) from None
    address = address or os.environ.get("RAY_ADDRESS") or None
    if not ray.is_initialized():
        if address:
            ray.init(address=address, log_to_driver=False)
        else:  # a local instance sized to --workers
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
    # on a cluster every CPU may take an episode; locally, --workers of them
    return RayPool(processes=None if address else workers)


def run_all(tasks: Sequence[Task], out_file: Path, workers: int,
            on_done: Callable[[dict, int, int], None] | None = None,
            executor: str = "local", address: str | None = None) -> list[dict]:
    """Run what ``out_file`` does not hold yet; append each episode as a JSON line."""
    done = load_episodes(out_file)
    have = {e["key"] for e in done}
    todo = [t for t in tasks if t.key not in have]
    total = len(tasks)
    with out_file.open("a") as f:
        if workers <= 1 and executor == "local":
            results: Iterable[dict] = map(run_task, todo)
            pool = None
        else:
            pool = make_pool(executor, workers, address)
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
