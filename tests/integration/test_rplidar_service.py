"""foam-lidar with an RPLIDAR on a serial port (a pty speaking the protocol), over Zenoh."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from foam_common import messages as m
from foam_common.bus import Bus, query_status
from foam_common.config import load_config
from tests.integration.procs import Procs, wait_for
from tests.rplidar_device import FakeRplidar

pytestmark = pytest.mark.integration


def device_status(bus: Bus) -> dict:
    lidar = [s for s in query_status(bus.session, bus.keys, 5.0) if s.get("service") == "lidar"]
    assert lidar, "no status from foam-lidar"
    return lidar[0]["device"]


def test_serial_lidar_publishes_scans_and_occupancy_and_survives_unplugging(
        router_endpoint, tmp_path):
    # GIVEN an RPLIDAR S1 behind a udev-style symlink, an obstacle 1.5 m off the nose
    dev = FakeRplidar(tmp_path / "rplidar", obstacle_deg=0.0, obstacle_m=1.5, wall_m=5.0)
    bus = Bus.open(load_config(overrides=[f"zenoh.connect={router_endpoint}"], env={}), "test")
    scans: list[m.LidarScan] = []
    occ: list[m.SectorOccupancy] = []
    try:
        bus.subscribe(bus.keys.scan, m.LidarScan, lambda x, t: scans.append(x))
        bus.subscribe(bus.keys.lidar_occupancy, m.SectorOccupancy, lambda x, t: occ.append(x))
        with Procs(router_endpoint, tmp_path) as procs:
            procs.start("lidar", "--source", f"serial:{dev.link}", "--baud", "256000")
            # WHEN it runs
            assert wait_for(lambda: len(scans) >= 5 and len(occ) >= 5, 30), procs.log("lidar")
            # THEN the scan is in FLU with the obstacle on the nose, and eq. 2 sees it ahead
            s = scans[-1]
            assert s.range_max_m == 40.0
            assert s.ranges_m[0] == pytest.approx(1.5, abs=0.01)
            assert s.ranges_m[round(math.pi / s.angle_increment_rad)] == pytest.approx(5.0,
                                                                                     abs=0.01)
            o = occ[-1]
            assert int(np.argmax(o.occupancy)) == o.sectors // 2
            assert o.free_distance_m[o.sectors // 2] < 1.5
            assert device_status(bus)["model"] == "S1"

            # WHEN the device is unplugged and comes back
            dev.vanish()
            time.sleep(3.0)  # silent for longer than the driver's silence limit
            assert procs.procs["lidar"].poll() is None, procs.log("lidar")  # no crash
            n = len(scans)
            dev.open()
            # THEN scans resume on the same path, and the service never exited
            assert wait_for(lambda: len(scans) >= n + 5, 30), procs.log("lidar")
            assert device_status(bus)["opened"] >= 2
            assert "device lost" in procs.log("lidar")
    finally:
        bus.close()
        dev.close()
