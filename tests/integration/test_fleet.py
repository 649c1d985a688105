"""A fleet over real processes and a real router on loopback: one sim flies two vehicles,
each with its own lidar and planner on its own keys."""

from __future__ import annotations

import json
import threading

import pytest

from tests.integration.procs import Procs, wait_for

pytestmark = pytest.mark.integration

VIDS = ("uav1", "uav2")
# crossing seed 1: the two vehicles' straight lines meet in the middle of the forest
SEED = "1"


def fly(procs: Procs, out, *extra: str, during=None) -> dict:
    sim = procs.start("sim", "--world", "crossing", "--seed", SEED, "--vehicles", "2",
                      "--exit-after", "--result-json", str(out), *extra)
    if during is not None:
        threading.Thread(target=during, daemon=True).start()
    try:
        sim.wait(300)
    finally:
        procs.procs.pop("sim", None)
        if sim.poll() is None:
            sim.kill()
    assert out.exists(), procs.log("sim")[-3000:]
    return json.loads(out.read_text())


def test_two_vehicles_swap_places_through_the_forest(router_endpoint, tmp_path):
    # GIVEN each vehicle's lidar and planner as processes, on its own vehicle id
    with Procs(router_endpoint, tmp_path, ["planner.w_camera=0"]) as procs:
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


def test_a_vehicle_that_loses_its_planner_holds_and_the_other_flies_on(router_endpoint,
                                                                        tmp_path):
    # GIVEN both vehicles' services, and uav2's planner stopped a few seconds in
    with Procs(router_endpoint, tmp_path, ["planner.w_camera=0", "sim.t_max_s=20"]) as procs:
        for vid in VIDS:
            for name in ("lidar", "planner"):
                procs.start(name, vehicle_id=vid)

        def kill_uav2_planner() -> None:
            wait_for(lambda: "flying" in procs.log("sim") or "services alive" in
                     procs.log("sim"), 60)
            wait_for(lambda: False, 3.0)
            procs.stop("planner-uav2")

        record = fly(procs, tmp_path / "result.json", during=kill_uav2_planner)
    vehicles = {v["vehicle_id"]: v for v in record["vehicles"]}
    # THEN uav1 reaches its goal; uav2 stops where it was (no command: the sim's
    # autopilot holds) and times out, and nobody collides
    assert vehicles["uav1"]["result"]["outcome"] == "success"
    assert vehicles["uav2"]["result"]["outcome"] == "timeout"
    track = vehicles["uav2"]["trajectory"]
    assert max(abs(row[4]) for row in track[-30:]) < 0.3  # hovering at the end
