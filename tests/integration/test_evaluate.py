"""`foam evaluate` end to end: well-formed outputs, determinism, clear errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from sim.evaluation import EpisodeError, Task, run_task

pytestmark = [pytest.mark.integration, pytest.mark.slow]
FOAM = str(Path(sys.executable).parent / "foam")
CELL_FIELDS = {"world", "speed_m_s", "planner", "episodes", "successes", "collisions",
               "timeouts", "success_rate", "ci_low", "ci_high", "mean_time_s",
               "mean_path_ratio", "mean_deviation_m", "min_clearance_m"}


def test_a_two_seed_evaluation_over_two_planners(tmp_path):
    out = tmp_path / "ev"
    r = subprocess.run([FOAM, "evaluate", "--world", "pole", "--speeds", "4.5", "--seeds", "2",
                        "--planners", "foam,straight", "--workers", "2", "--out", str(out)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    results = json.loads((out / "results.json").read_text())
    cells = results["cells"]
    assert len(cells) == 2 and all(set(c) >= CELL_FIELDS for c in cells)
    assert {c["planner"] for c in cells} == {"foam", "straight"}
    assert all(c["episodes"] == 2 for c in cells)
    assert all(0 <= c["ci_low"] <= c["success_rate"] <= c["ci_high"] <= 1 for c in cells)
    straight = next(c for c in cells if c["planner"] == "straight")
    assert straight["successes"] == 0  # the pole stands on the line: the floor fails
    md = (out / "results.md").read_text()
    assert md.count("\n| pole |") == 2
    for png in ("success_pole.png", "map_pole_foam.png", "map_pole_straight.png"):
        assert (out / png).stat().st_size > 5000
    # resuming runs nothing new and gives the same table
    r2 = subprocess.run([FOAM, "evaluate", "--world", "pole", "--speeds", "4.5", "--seeds", "2",
                         "--planners", "foam,straight", "--workers", "2", "--out", str(out)],
                        capture_output=True, text=True, timeout=600)
    assert r2.returncode == 0
    assert (out / "episodes.jsonl").read_text().count("\n") == 4
    assert json.loads((out / "results.json").read_text())["cells"] == cells


def test_the_same_seed_gives_the_same_numbers():
    t = Task("forest", 4.5, "lidar-only", 5, ("sim.t_max_s=15",))
    a, b = run_task(t), run_task(t)
    wall = {"command_latency_ms_p50", "command_latency_ms_p99"}  # compute time: wall clock
    assert {k: v for k, v in a.items() if k not in wall} == \
        {k: v for k, v in b.items() if k not in wall}
    assert len(a["trajectory"]) > 10


def test_over_zenoh_the_real_services_fly_the_episode():
    # the real services over a router fly the episode the inproc cores fly. Equal to the
    # last bit only on an idle machine (test_lockstep_equivalence.py: on a loaded one a
    # late sample can change a decision), so the outcome is what is compared here
    over = ("sim.t_max_s=15", "sim.lockstep_timeout_s=20")
    a = run_task(Task("pole", 4.5, "foam", 1, over, "inproc"))
    b = run_task(Task("pole", 4.5, "foam", 1, over, "zenoh"))
    assert b["transport"] == "zenoh" and b["outcome"] == a["outcome"] == "success"
    assert b["key"] == a["key"] and len(b["trajectory"]) > 20
    assert b["path_ratio"] == pytest.approx(a["path_ratio"], rel=0.5)


@pytest.mark.parametrize("args, message", [
    (["--world", "mars"], "--worlds: mars not among"),
    (["--planners", "best"], "--planners: best not among"),
    (["--speeds", "fast"], "--speeds 'fast'"),
    (["--seeds", "x"], "--seeds 'x'"),
])
def test_bad_input_is_refused_before_anything_runs(tmp_path, args, message):
    r = subprocess.run([FOAM, "evaluate", *args, "--out", str(tmp_path / "x")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode != 0
    assert message in r.stderr
    assert not (tmp_path / "x" / "episodes.jsonl").exists()


def test_a_sweep_on_a_local_ray_instance_gives_the_local_pools_results(tmp_path):
    pytest.importorskip("ray")
    sweep = ["--world", "pole", "--seeds", "3", "--planners", "lidar-only,straight",
             "--workers", "2"]
    out = {}
    for executor in ("local", "ray"):
        r = subprocess.run([FOAM, "evaluate", *sweep, "--executor", executor, "--out",
                            str(tmp_path / executor)], capture_output=True, text=True,
                           timeout=600)
        assert r.returncode == 0, r.stdout[-1500:] + r.stderr[-1500:]
        out[executor] = json.loads((tmp_path / executor / "results.json").read_text())
    assert out["ray"]["meta"]["executor"] == "ray"
    assert out["ray"]["cells"] == out["local"]["cells"]
    episodes = {ex: sorted((json.loads(line)["key"], json.loads(line)["time_s"]) for line in
                           (tmp_path / ex / "episodes.jsonl").read_text().splitlines())
                for ex in out}
    assert episodes["ray"] == episodes["local"] and len(episodes["ray"]) == 6


def test_an_episode_that_fails_is_named_in_one_line():
    with pytest.raises(EpisodeError, match=r"no-such-world seed 3, foam at 4.5 m/s: "):
        run_task(Task("no-such-world", 4.5, "foam", 3))
