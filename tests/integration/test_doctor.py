"""`foam doctor` against real parts: the sim autopilot over UDP MAVLink (PX4 and ArduPilot),
the pseudo-terminal RPLIDAR, video files as the camera, the real router and services.
Each failure a user meets at bring-up gives its FAIL line and its advice."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from foam_common import messages as m
from foam_common.bus import Bus
from foam_common.config import load_config
from sim.autopilot import AutopilotThread
from tests.conftest import free_port
from tests.integration.procs import Procs, wait_for
from tests.rplidar_device import FakeRplidar

pytestmark = pytest.mark.integration

FOAM = str(Path(sys.executable).parent / "foam")


def doctor(*args: str, timeout: float = 60.0) -> tuple[int, dict[str, dict]]:
    r = subprocess.run([FOAM, "doctor", *args, "--json", "--log-level", "WARNING"],
                       capture_output=True, text=True, timeout=timeout)
    assert r.stdout, r.stderr
    report = json.loads(r.stdout)
    return r.returncode, {f"{c['group']}/{c['name']}": c for c in report["checks"]}


# ---------------------------------------------------------------- the autopilot

FIRMWARE = {"px4": "px4 1.14.3", "ardupilot": "ardupilot 4.5.7"}
LOSS_PARAM = {"px4": "COM_OF_LOSS_T", "ardupilot": "GUID_TIMEOUT"}


@pytest.mark.parametrize("kind", ["px4", "ardupilot"])
def test_autopilot_at_its_defaults_passes(kind):
    port = free_port()
    with AutopilotThread(kind, port):
        rc, c = doctor("autopilot", "--connection", f"udpin:127.0.0.1:{port}", "--duration",
                       "1.5")
    assert rc == 0, c
    assert c["autopilot/heartbeat"]["status"] == "ok"
    assert kind in c["autopilot/heartbeat"]["measured"]
    assert c["autopilot/firmware"]["measured"] == FIRMWARE[kind]
    assert c["autopilot/LOCAL_POSITION"]["status"] == "ok"
    # ArduCopter's default 3 s is a warning (a blind 13 m at 4.5 m/s: docs/reliability.md)
    assert c[f"autopilot/{LOSS_PARAM[kind]}"]["status"] == ("ok" if kind == "px4" else "warn")
    if kind == "ardupilot":
        assert c["autopilot/EKF origin"]["status"] == "ok"


@pytest.mark.parametrize("kind", ["px4", "ardupilot"])
def test_a_loss_timeout_with_the_wrong_value_fails_with_its_advice(kind):
    port = free_port()
    with AutopilotThread(kind, port, params={LOSS_PARAM[kind]: 10.0}):
        rc, c = doctor("autopilot", "--connection", f"udpin:127.0.0.1:{port}", "--duration",
                       "1.5")
    assert rc == 1
    bad = c[f"autopilot/{LOSS_PARAM[kind]}"]
    assert bad["status"] == "FAIL" and bad["measured"] == "10 s"
    assert f"set {LOSS_PARAM[kind]} = 1" in bad["advice"] and "45 m" in bad["advice"]


@pytest.mark.parametrize("kind", ["px4", "ardupilot"])
def test_no_position_estimate_fails(kind):
    port = free_port()
    with AutopilotThread(kind, port, position_valid=False):
        rc, c = doctor("autopilot", "--connection", f"udpin:127.0.0.1:{port}", "--duration",
                       "1.5")
    assert rc == 1
    assert c["autopilot/position"]["status"] == "FAIL"
    assert "no position estimate" in c["autopilot/position"]["measured"]
    assert c["autopilot/ATTITUDE"]["status"] == "ok"  # the link itself works
    if kind == "ardupilot":
        assert c["autopilot/EKF origin"]["status"] == "FAIL"


def test_no_autopilot_on_the_link_fails_with_the_wiring_advice():
    rc, c = doctor("autopilot", "--connection", f"udpin:127.0.0.1:{free_port()}")
    assert rc == 1
    assert c["autopilot/heartbeat"]["status"] == "FAIL"
    assert "wiring" in c["autopilot/heartbeat"]["advice"]


# ---------------------------------------------------------------- the lidar


def lidar_doctor(path: Path, *args: str) -> tuple[int, dict[str, dict]]:
    return doctor("lidar", "--set", f"lidar.source=serial:{path}", "--duration", "1.5", *args)


def test_a_healthy_lidar_with_an_object_at_the_nose(tmp_path):
    dev = FakeRplidar(tmp_path / "rplidar", obstacle_deg=0.0, obstacle_m=1.0, baud=256000)
    try:
        rc, c = lidar_doctor(dev.link, "--hold", "nose")
    finally:
        dev.close()
    assert rc == 0, c
    assert c["lidar/device"]["measured"].startswith("RPLIDAR S1")
    assert 8.0 < float(c["lidar/scan rate"]["measured"].split()[0]) < 12.0
    assert c["lidar/orientation nose"]["status"] == "ok"


def test_a_mirrored_lidar_fails_at_the_left_and_upside_down_fixes_it(tmp_path):
    # an object on the left is clockwise 270 deg; mounted upside down the device reads 90
    dev = FakeRplidar(tmp_path / "rplidar", obstacle_deg=270.0, obstacle_m=1.0, mirrored=True)
    try:
        rc, c = lidar_doctor(dev.link, "--hold", "left")
        rc_fixed, fixed = lidar_doctor(dev.link, "--hold", "left", "--set",
                                       "lidar.upside_down=true")
    finally:
        dev.close()
    assert rc == 1
    assert c["lidar/orientation left"]["status"] == "FAIL"
    assert "lidar.upside_down = true" in c["lidar/orientation left"]["advice"]
    assert rc_fixed == 0 and fixed["lidar/orientation left"]["status"] == "ok"


def test_a_wrong_baud_an_unplugged_device_and_a_covered_window(tmp_path):
    dev = FakeRplidar(tmp_path / "rplidar", baud=256000)
    try:
        rc, c = lidar_doctor(dev.link, "--set", "lidar.baud=115200")
    finally:
        dev.close()
    assert rc == 1 and c["lidar/device"]["status"] == "FAIL"
    assert "115200 baud" in c["lidar/device"]["measured"]
    assert "lidar.baud" in c["lidar/device"]["advice"]

    rc, c = lidar_doctor(dev.link)  # closed: the path is gone
    assert rc == 1 and "does not exist" in c["lidar/device"]["measured"]
    assert "unplugged" in c["lidar/device"]["advice"]

    dark = FakeRplidar(tmp_path / "covered", no_return=True)
    try:
        rc, c = lidar_doctor(dark.link)
    finally:
        dark.close()
    assert rc == 1 and c["lidar/no returns"]["status"] == "FAIL"


def test_the_lidar_held_by_its_service_is_checked_on_the_bus(tmp_path, router_endpoint):
    dev = FakeRplidar(tmp_path / "rplidar", obstacle_deg=0.0, obstacle_m=1.0)
    try:
        with Procs(router_endpoint, tmp_path) as procs:
            procs.start("lidar", "--source", f"serial:{dev.link}")
            with Bus.open(load_config(None, [f"zenoh.connect={router_endpoint}"]), "t") as bus:
                got: list = []
                bus.subscribe(bus.keys.scan, m.LidarScan, lambda s, t: got.append(s))
                assert wait_for(lambda: len(got) > 3, 20), procs.log("lidar")
            rc, c = doctor("lidar", "--hold", "nose", "--connect", router_endpoint, "--set",
                           f"lidar.source=serial:{dev.link}", "--duration", "1.5")
    finally:
        dev.close()
    assert rc == 0, c
    assert "from the bus" in c["lidar/source"]["measured"]
    assert c["lidar/orientation nose"]["status"] == "ok"


# ---------------------------------------------------------------- the camera


def write_video(path: Path, frames) -> None:
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30, (640, 480), False)
    for f in frames:
        w.write(f)
    w.release()


def test_camera_from_a_video_file(tmp_path):
    rng = np.random.default_rng(0)
    tex = cv2.GaussianBlur((rng.random((480, 760)) * 255).astype(np.uint8), (0, 0), 1.5)
    write_video(tmp_path / "bench.avi", (tex[:, 3 * i:640 + 3 * i].copy() for i in range(30)))
    write_video(tmp_path / "cap.avi", (np.full((480, 640), 3, np.uint8) for _ in range(30)))
    # a 1 m board 1.25 m away spanning columns 64..576 (512 px): f = 640 px, hfov 53 deg
    rc, c = doctor("camera", "--camera-source", str(tmp_path / "bench.avi"), "--fov-target",
                   "1.0,1.25,64,576", "--snapshot", str(tmp_path / "snap.png"))
    assert c["camera/resolution"]["measured"] == "640x480"
    assert c["camera/corners"]["status"] == "ok" and c["camera/exposure"]["status"] == "ok"
    fov = c["camera/field of view"]
    assert fov["status"] == "FAIL" and fov["measured"].startswith("53.1 deg")
    assert "sectors.hfov_deg = 53" in fov["advice"]
    assert rc == 1 and cv2.imread(str(tmp_path / "snap.png")).shape == (480, 640, 3)

    rc, c = doctor("camera", "--camera-source", str(tmp_path / "cap.avi"))
    assert rc == 1
    assert c["camera/exposure"]["status"] == "FAIL" and c["camera/corners"]["status"] == "FAIL"

    rc, c = doctor("camera", "--camera-source", str(tmp_path / "none.avi"))
    assert rc == 1 and c["camera/source"]["status"] == "FAIL"


# ---------------------------------------------------------------- the bus and the clocks


def test_bus_rates_missing_services_and_clocks(tmp_path, router_endpoint):
    port = free_port()
    with AutopilotThread("px4", port), Procs(router_endpoint, tmp_path) as procs:
        procs.start("lidar")
        procs.start("mavlink", "--connection", f"udpin:127.0.0.1:{port}")
        with Bus.open(load_config(None, [f"zenoh.connect={router_endpoint}"]), "t") as bus:
            pub = bus.publisher(bus.keys.scan)
            stop = threading.Event()

            def feed() -> None:  # a lidar driver's 10 Hz turns
                i = 0
                while not stop.is_set():
                    i += 1
                    pub.put(m.LidarScan(time.time_ns(), i, -math.pi, 2 * math.pi / 720, 40.0,
                                        np.full(720, 6.0, np.float32)))
                    time.sleep(0.1)

            feeder = threading.Thread(target=feed, daemon=True)
            feeder.start()
            try:
                got: list = []
                bus.subscribe(bus.keys.state, m.VehicleState, lambda s, t: got.append(s))
                assert wait_for(lambda: len(got) > 5, 20), procs.log("mavlink")
                rc, c = doctor("bus", "clocks", "--connect", router_endpoint, "--expect",
                               "lidar,mavlink", "--duration", "2")
                rc_all, c_all = doctor("bus", "--connect", router_endpoint, "--duration", "1")
            finally:
                stop.set()
                feeder.join(2)
    assert rc == 0, c
    assert c["bus/router"]["status"] == "ok" and c["bus/services"]["status"] == "ok"
    assert c["bus/lidar occupancy"]["status"] == "ok"
    assert c["bus/vehicle state"]["status"] == "ok"  # the bridge at 50 Hz from the autopilot
    assert c["clocks/state"]["status"] == "ok"
    assert rc_all == 1
    assert "missing: camera, planner" in c_all["bus/services"]["measured"]
    assert "foam@camera" in c_all["bus/services"]["advice"]


def test_no_router_fails_with_its_advice():
    rc, c = doctor("bus", "--connect", f"tcp/127.0.0.1:{free_port()}")
    assert rc == 1 and c["bus/router"]["status"] == "FAIL"
    assert "foam-router" in c["bus/router"]["advice"]
