"""A fleet over real processes and a real router on loopback: one sim flies two vehicles,
each with its own lidar and planner on its own keys."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import free_port
from tests.integration.procs import Procs, run_sim, wait_for

pytestmark = pytest.mark.integration

VIDS = ("uav1", "uav2")
LIDAR_ONLY = ["planner.w_camera=0", "planner.w_lidar=1"]
# crossing seed 1: the two vehicles' straight lines meet in the middle of the forest
SEED = "1"


def fly(procs: Procs, out, during=None) -> dict:
    """The sim flying both vehicles through the crossing, ``during`` beside it."""
    if during is not None:
        threading.Thread(target=during, daemon=True).start()
    return run_sim(procs, "crossing", int(SEED), out, "--vehicles", "2", timeout_s=300)


def test_two_vehicles_swap_places_through_the_forest(router_endpoint, tmp_path):
    # GIVEN each vehicle's lidar and planner as processes, on its own vehicle id
    with Procs(router_endpoint, tmp_path, LIDAR_ONLY) as procs:
        for vid in VIDS:
            for name in ("lidar", "planner"):
                procs.start(name, vehicle_id=vid)
        # WHEN the sim flies both through the crossing, where their courses meet
        record = fly(procs, tmp_path / "result.json")
    # THEN both reach their goals, each flown by its own planner, and never touch
    vehicles = {v["vehicle_id"]: v["result"] for v in record["vehicles"]}
    assert set(vehicles) == set(VIDS)
    assert all(r["outcome"] == "success" for r in vehicles.values()), vehicles
    assert record["result"]["outcome"] == "success"
    assert record["result"]["min_separation_m"] > 0.6
    ends = [v["trajectory"][-1][1:3] for v in record["vehicles"]]
    assert abs(ends[0][0] - ends[1][0]) + abs(ends[0][1] - ends[1][1]) > 30  # goals apart
    for vid in VIDS:
        assert "Traceback" not in procs.log(f"planner-{vid}")


@pytest.mark.parametrize("lost, other", [("uav1", "uav2"), ("uav2", "uav1")])
def test_a_vehicle_that_loses_its_planner_holds_and_the_other_flies_on(router_endpoint,
                                                                        tmp_path, lost,
                                                                        other):
    # GIVEN both vehicles' services, and one planner stopped a few seconds in: that vehicle
    # holds on the line the other flies; uav2 gives way to uav1, and uav1, with the right
    # of way, flies around a uav2 that hovers
    with Procs(router_endpoint, tmp_path, [*LIDAR_ONLY, "sim.t_max_s=20"]) as procs:
        for vid in VIDS:
            for name in ("lidar", "planner"):
                procs.start(name, vehicle_id=vid)

        sim_log = tmp_path / "sim.log"

        def stop_planner() -> None:
            wait_for(lambda: sim_log.exists() and "waiting -> flying" in sim_log.read_text(),
                     60)
            time.sleep(3.0)
            procs.stop(f"planner-{lost}")

        record = fly(procs, tmp_path / "result.json", during=stop_planner)
    vehicles = {v["vehicle_id"]: v for v in record["vehicles"]}
    # THEN the other reaches its goal; the lost one stops where it was (no command: the
    # sim's autopilot holds) and times out, and nobody collides
    assert vehicles[other]["result"]["outcome"] == "success"
    assert vehicles[lost]["result"]["outcome"] == "timeout"
    track = vehicles[lost]["trajectory"]
    assert max(abs(row[4]) for row in track[-30:]) < 0.3  # hovering at the end


# ---------------------------------------------------------------- the fleet in-process


def open_field(ring_m: float = 5.0):
    """A crossing without trees: what the vehicles meet is each other."""
    import dataclasses

    from sim.worlds import crossing

    w = crossing(0)
    return dataclasses.replace(w, cylinders=(), _cache={},
                               extra={**w.extra, "ring_m": ring_m, "phase_rad": 0.0,
                                      "yaw_offsets_rad": (0.0,) * 8})


def fleet_configs(n: int, preset: str = "foam", *overrides: str):
    from foam_common.config import load_config, planner_preset
    from foam_common.keys import vehicle_ids

    return [load_config(overrides=[*planner_preset(preset), *overrides, f"vehicle_id={v}"],
                        env={}) for v in vehicle_ids(n)]


def test_the_crossing_places_each_vehicle_across_the_middle_from_its_goal():
    from sim.worlds import build_world, place_vehicles

    w = build_world("crossing", 3)
    places = place_vehicles(w, 3)
    assert place_vehicles(w, 1) == [w]
    starts = [p.start_xy_m for p in places]
    for p in places:  # on the ring, the goal opposite, the trees the same
        assert abs(math.hypot(*p.start_xy_m) - 20.0) < 1e-9
        assert p.goal_xy_m == pytest.approx((-p.start_xy_m[0], -p.start_xy_m[1]))
        assert p.cylinders == w.cylinders
        assert min(w.clearance_m(*p.start_xy_m), w.clearance_m(*p.goal_xy_m)) > 2.5
    # evenly spaced: 120 deg apart
    assert math.dist(starts[0], starts[1]) == pytest.approx(20.0 * math.sqrt(3))
    with pytest.raises(ValueError, match="place for one vehicle"):
        place_vehicles(build_world("forest", 0), 2)


def test_each_vehicle_is_in_the_others_scans():
    from sim.fleet import Fleet

    fleet = Fleet(open_field(), fleet_configs(2))
    try:
        # two vehicles 10 m apart on a line, nothing else in the world
        _, scan = fleet.episodes[0].sensors()
        r = np.asarray(scan.ranges_m)
        hit = np.isfinite(r) & (r > 0)
        assert hit.any()
        bearing = scan.angle_min_rad + scan.angle_increment_rad * np.flatnonzero(hit)
        yaw = fleet.episodes[0].quad.yaw
        # ... seen where the other is (along -x from (5, 0)), its near side 9.7 m off
        assert np.allclose(np.cos(bearing + yaw), -1.0, atol=0.01)
        assert abs(float(r[hit].min()) - 9.7) < 0.05 and float(r[hit].max()) < 10.0
    finally:
        fleet.close()


def test_two_vehicles_flying_straight_at_each_other_both_collide():
    from sim.fleet import Fleet
    from sim.inproc import Pipeline, run_fleet

    cfgs = fleet_configs(2, "straight")
    fleet = Fleet(open_field(), cfgs, camera=False, lidar=False)
    try:
        results = run_fleet(fleet, [Pipeline(c) for c in cfgs])
    finally:
        fleet.close()
    assert [r.outcome for r in results] == ["vehicle-collision"] * 2
    assert results[0].collided_with == "vehicle uav2"
    assert results[1].collided_with == "vehicle uav1"
    assert abs(results[0].collision_position_enu_m[0]) < 1.0  # they met in the middle
    # ... and the sim can say so on the bus
    from foam_common.codec import decode, encode
    from foam_common.messages import EpisodeResult

    assert decode(encode(results[0]), EpisodeResult).outcome == "vehicle-collision"


def test_two_vehicles_meeting_head_on_pass_each_other():
    from sim.fleet import Fleet
    from sim.inproc import Pipeline, run_fleet

    cfgs = fleet_configs(2, "lidar-only")
    fleet = Fleet(open_field(8.0), cfgs, camera=False)
    try:
        results = run_fleet(fleet, [Pipeline(c) for c in cfgs])
    finally:
        fleet.close()
    assert [r.outcome for r in results] == ["success", "success"]
    assert fleet.min_separation_m > 1.0  # two radii and more


# ---------------------------------------------------------------- the deployed shape


def test_perception_on_the_ground_a_router_per_vehicle_and_one_link_lost(tmp_path):
    """``foam demo --perception ground``: each vehicle's planner on its own router joined
    to the ground station's, where every vehicle's lidar perception and the sim run. One
    vehicle's router killed mid-flight: that vehicle holds, the other reaches its goal."""
    run = tmp_path / "run"
    demo = subprocess.Popen(
        [str(Path(sys.executable).parent / "foam"), "demo", "--world", "crossing",
         "--seed", SEED, "--vehicles", "2", "--planner", "lidar-only", "--perception",
         "ground", "--ground-services", "lidar", "--services", "lidar,planner,sim",
         "--listen", f"tcp/127.0.0.1:{free_port()}", "--set", "sim.t_max_s=20",
         "--run-dir", str(run)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out: list[str] = []
    threading.Thread(target=lambda: out.extend(demo.stdout), daemon=True).start()
    try:
        assert wait_for(lambda: any("started sim" in line for line in out), 60), out
        pid = int(next(re.search(r"router-uav2 \(pid (\d+)\)", line).group(1)
                       for line in out if "started router-uav2" in line))
        sim_log = run / "sim.log"
        assert wait_for(lambda: sim_log.exists() and "-> flying" in sim_log.read_text(), 90)
        time.sleep(3.0)
        os.kill(pid, signal.SIGKILL)
        demo.wait(240)
    finally:
        if demo.poll() is None:
            demo.kill()
    text = "".join(out)
    # the planners dialled their vehicles' routers, the lidars the ground station's
    logs = {p.stem: p.read_text() for p in run.glob("*.log")}
    ground = re.search(r"router listening on (tcp/[\d.:]+)", text)
    assert ground, text
    for vid in VIDS:
        assert ground.group(1) not in logs[f"planner-{vid}"].split("opening a client")[1][:120]
        assert ground.group(1) in logs[f"lidar-{vid}"].split("opening a client")[1][:120]
    record = json.loads((run / "result.json").read_text())
    vehicles = {v["vehicle_id"]: v for v in record["vehicles"]}
    assert vehicles["uav1"]["result"]["outcome"] == "success", text[-2000:]
    assert vehicles["uav2"]["result"]["outcome"] == "timeout", text[-2000:]
    assert max(abs(row[4]) for row in vehicles["uav2"]["trajectory"][-30:]) < 0.3
