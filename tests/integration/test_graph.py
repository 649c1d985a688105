"""The service graph as real processes over a real router on loopback, with the real sim."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest

from foam_common import messages as m
from foam_common.bus import Bus, query_status
from foam_common.config import load_config
from foam_common.keys import SimKeys
from tests.conftest import free_port
from tests.integration.procs import Procs, run_sim, wait_for

pytestmark = pytest.mark.integration


def client(endpoint: str, name: str = "test") -> Bus:
    return Bus.open(load_config(overrides=[f"zenoh.connect={endpoint}"], env={}), name)


def test_every_message_type_crosses_between_processes(router_endpoint, tmp_path):
    # GIVEN another process publishing one sample of every message type, repeatedly
    code = (
        "import sys, time\n"
        "from tests.unit.test_codec import SAMPLES\n"
        "from foam_common.bus import Bus\n"
        "from foam_common.config import load_config\n"
        f"bus = Bus.open(load_config(overrides=['zenoh.connect={router_endpoint}']), 'pub')\n"
        "pubs = [bus.publisher(f'test/{i}') for i in range(len(SAMPLES))]\n"
        "for _ in range(100):\n"
        "    for p, s in zip(pubs, SAMPLES): p.put(s)\n"
        "    time.sleep(0.05)\n"
        "bus.close()\n")
    from tests.unit.test_codec import SAMPLES

    bus = client(router_endpoint)
    got: dict[int, object] = {}
    try:
        for i, sample in enumerate(SAMPLES):
            bus.subscribe(f"test/{i}", type(sample), lambda msg, t, i=i: got.setdefault(i, msg))
        time.sleep(0.3)
        proc = subprocess.Popen([sys.executable, "-c", code], cwd=str(tmp_path.parent),
                                env={**os.environ,
                                     "PYTHONPATH": str(Path(__file__).resolve().parents[2])})
        # THEN each arrives decoded and equal
        assert wait_for(lambda: len(got) == len(SAMPLES), 15)
        proc.kill()
        proc.wait()
        for i, sample in enumerate(SAMPLES):
            assert got[i] == sample, type(sample).__name__
    finally:
        bus.close()


@pytest.mark.slow
@pytest.mark.parametrize("world, seed", [("pole", 0), ("forest", 0)])
def test_the_full_graph_flies_to_the_goal(router_endpoint, tmp_path, world, seed):
    with Procs(router_endpoint, tmp_path) as procs:
        for name in ("camera", "lidar", "planner"):
            procs.start(name)
        record = run_sim(procs, world, seed, tmp_path / "result.json")
        for name in ("camera", "lidar", "planner"):
            assert procs.procs[name].poll() is None, f"{name} died"
    r = record["result"]
    assert r["outcome"] == "success", r
    assert float(r["min_clearance_m"]) > 0


class Recorder:
    """Decisions, commands and the sim clock as the graph publishes them."""

    def __init__(self, bus: Bus) -> None:
        self.lock = threading.Lock()
        self.decisions: list[m.PlannerDecision] = []
        self.commands: list[m.VelocityCommand] = []
        self.sim_ns = 0
        bus.subscribe(bus.keys.decision, m.PlannerDecision, lambda d, t: self._add(
            self.decisions, d))
        bus.subscribe(bus.keys.command, m.VelocityCommand, lambda c, t: self._add(
            self.commands, c))
        bus.subscribe(SimKeys.clock, m.SimClock, lambda c, t: setattr(self, "sim_ns",
                                                                     c.stamp_ns))

    def _add(self, lst: list, x: object) -> None:
        with self.lock:
            lst.append(x)


@pytest.mark.slow
def test_losing_the_camera_then_the_lidar_mid_flight(router_endpoint, tmp_path):
    bus = client(router_endpoint)
    rec = Recorder(bus)
    try:
        with Procs(router_endpoint, tmp_path, ["sim.t_max_s=14"]) as procs:
            for name in ("camera", "lidar", "planner"):
                procs.start(name)
            sim = procs.start("sim", "--world", "pole", "--exit-after", "--result-json",
                              str(tmp_path / "r1.json"))
            # WHEN the camera is killed 1.5 s into the flight
            assert wait_for(lambda: rec.sim_ns > 1.5e9, 60)
            procs.stop("camera", 9)
            killed_ns = rec.sim_ns  # the sim may have run on a little while the kill landed
            assert sim.wait(120) == 0, procs.log("sim")[-2000:]
            procs.procs.pop("sim")
        # THEN the planner flew lidar-only, slower, and the mission completed
        result = json.loads((tmp_path / "r1.json").read_text())["result"]
        assert result["outcome"] == "success"
        stale_ns = killed_ns + 0.5e9  # the camera's staleness limit (0.3 s) and a margin
        after = [d for d in rec.decisions if d.stamp_ns > stale_ns and d.mode != "arrived"]
        from collections import Counter

        used = Counter(d.sensors for d in after)
        assert after and used["fused"] == used["camera-only"] == 0, used  # the dead camera: never
        assert used["lidar-only"] >= 0.9 * len(after), used
        assert max(c.speed_m_s for c in rec.commands if c.stamp_ns > stale_ns) <= 3.0 + 1e-9

        rec.decisions.clear()
        rec.commands.clear()
        rec.sim_ns = 0
        with Procs(router_endpoint, tmp_path, ["sim.t_max_s=6"]) as procs:
            for name in ("camera", "lidar", "planner"):
                procs.start(name)
            sim = procs.start("sim", "--world", "pole", "--exit-after")
            assert wait_for(lambda: rec.sim_ns > 1.0e9, 60)
            procs.stop("camera", 9)
            assert wait_for(lambda: rec.sim_ns > 2.0e9, 60)
            procs.stop("lidar", 9)
            sim.wait(120)
            procs.procs.pop("sim")
        # THEN a stop command follows within the staleness limit, then silence
        cfg = load_config(env={})
        failsafe = [d for d in rec.decisions if d.mode == "failsafe"]
        assert failsafe, [d.mode for d in rec.decisions][-20:]
        last_lidar_ok = max(d.stamp_ns for d in rec.decisions if d.sensors == "lidar-only")
        first = failsafe[0]
        assert first.commanded
        assert (first.stamp_ns - last_lidar_ok) / 1e9 <= cfg.planner.lidar_timeout_s + 0.1
        stops = [c for c in rec.commands if c.stamp_ns >= first.stamp_ns]
        assert stops[0].hold and stops[0].speed_m_s == 0.0
        assert len(stops) == 1  # then silence: the autopilot's own failsafe governs
    finally:
        bus.close()


def test_malformed_payloads_on_every_input_key(router_endpoint, tmp_path):
    bus = client(router_endpoint)
    k = bus.keys
    inputs = {"camera": [k.image, k.state], "lidar": [k.scan, k.state],
              "planner": [k.camera_occupancy, k.lidar_occupancy, k.state, k.goal]}
    junk = [b"", b"\x00\x01garbage", json.dumps({"v": 1}).encode(),
            msgpack.packb({"v": 1, "type": "VehicleState", "stamp_ns": 1,
                                         "seq": 1, "position_enu_m": [float("nan"), 0, 0]}),
            msgpack.packb({"v": 1, "type": "LidarScan", "stamp_ns": 1, "seq": 1,
                                         "angle_min_rad": 0.0, "angle_increment_rad": 0.1,
                                         "range_max_m": 40.0, "ranges_m": b"\x00" * 7}),
            msgpack.packb({"v": 1, "type": "SectorOccupancy", "stamp_ns": 1,
                                         "seq": 1, "source": "lidar", "hfov_rad": 1.5,
                                         "occupancy": [0.5] * 9, "unknown": [False] * 8,
                                         "feature_count": [0] * 9,
                                         "nearest_range_m": [1.0] * 9,
                                         "free_distance_m": [1.0] * 9})]
    outputs: dict[str, list] = {"camera": [], "lidar": [], "planner": []}
    bus.subscribe(k.camera_occupancy, m.SectorOccupancy, lambda o, t: outputs["camera"]
                  .append(o))
    bus.subscribe(k.lidar_occupancy, m.SectorOccupancy, lambda o, t: outputs["lidar"].append(o))
    bus.subscribe(k.command, m.VelocityCommand, lambda c, t: outputs["planner"].append(c))
    try:
        with Procs(router_endpoint, tmp_path) as procs:
            for name in inputs:
                procs.start(name)
            assert wait_for(lambda: {s["service"] for s in query_status(bus.session, k, 1.0)}
                            >= set(inputs), 30)
            raw = {key: bus.session.declare_publisher(key) for keys in inputs.values()
                   for key in keys}
            time.sleep(0.5)
            for _ in range(3):
                for pub in raw.values():
                    for j in junk:
                        pub.put(j)
            time.sleep(1.0)
            # valid traffic still flows
            now = time.time_ns()
            state = m.VehicleState(now, 1, (0.0, 0.0, 2.0), (0.0, 0.0, 0.0), 0.0, 0.0, 0.0, 0.0,
                                   True, "OFFBOARD")
            pubs = {key: bus.publisher(key) for key in (k.image, k.scan, k.state, k.goal)}
            time.sleep(0.5)
            pubs[k.goal].put(m.Goal(now, 1, (30.0, 0.0, 2.0), 3.0, 1.0, None))
            for i in range(10):
                t = time.time_ns()
                rng = np.random.default_rng(i)
                img = (rng.random((240, 320)) * 255).astype(np.uint8)
                pubs[k.image].put(m.Image(t, i, 320, 240, "mono8", img.tobytes(), math.pi / 2))
                pubs[k.scan].put(m.LidarScan(t, i, -math.pi, 2 * math.pi / 360, 40.0,
                                             np.full(360, 20.0, np.float32)))
                pubs[k.state].put(m.VehicleState(t, i, *[getattr(state, f) for f in (
                    "position_enu_m", "velocity_enu_m_s", "roll_rad", "pitch_rad", "yaw_rad",
                    "yaw_rate_rad_s", "armed", "mode")]))
                time.sleep(0.1)
            assert wait_for(lambda: all(outputs.values()), 10), {n: len(v) for n, v in
                                                                 outputs.items()}
            status = {s["service"]: s for s in query_status(bus.session, k, 2.0)}
            for name, keys in inputs.items():
                assert procs.procs[name].poll() is None, f"{name} died"
                rejected = status[name]["counters"]["rejected"]
                assert rejected >= 3 * len(junk) * len(keys), (name, status[name]["counters"])
            for pub in raw.values():
                pub.undeclare()
    finally:
        bus.close()


def test_services_reconnect_after_a_router_restart(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router_cmd = [str(Path(sys.executable).parent / "foam"), "router",
                  "--listen", endpoint]
    router = subprocess.Popen(router_cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    bus = None
    try:
        time.sleep(1.0)
        with Procs(endpoint, tmp_path) as procs:
            procs.start("lidar")
            bus = client(endpoint)
            got: list = []
            bus.subscribe(bus.keys.lidar_occupancy, m.SectorOccupancy,
                          lambda o, t: got.append(time.monotonic()))
            pub = bus.publisher(bus.keys.scan)
            stop = threading.Event()

            def feed() -> None:
                i = 0
                while not stop.is_set():
                    i += 1
                    pub.put(m.LidarScan(time.time_ns(), i, -math.pi, 2 * math.pi / 360, 40.0,
                                        np.full(360, 5.0, np.float32)))
                    time.sleep(0.05)

            feeder = threading.Thread(target=feed, daemon=True)
            feeder.start()
            assert wait_for(lambda: len(got) > 5, 20)
            # WHEN the router dies and comes back on the same endpoint
            router.terminate()
            router.wait(10)
            time.sleep(1.0)
            n_before = len(got)
            restarted = time.monotonic()
            router = subprocess.Popen(router_cmd, stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL)
            # THEN traffic resumes within a few seconds
            assert wait_for(lambda: len(got) > n_before + 5, 20)
            resumed_after = got[n_before] - restarted
            stop.set()
            feeder.join()
            assert resumed_after < 10.0
            assert procs.procs["lidar"].poll() is None
    finally:
        if bus is not None:
            bus.close()
        router.terminate()
        router.wait(10)
