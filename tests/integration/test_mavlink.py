"""The bridge in the loop: sim -> sensors -> services -> planner -> bridge -> MAVLink -> sim."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import time

import pytest

from foam_common import messages as m
from foam_common.bus import Bus
from foam_common.config import load_config
from tests.conftest import free_port
from tests.integration.procs import Procs, wait_for

pytestmark = [pytest.mark.integration, pytest.mark.slow]
# the link is under test here, at the mission's speed, lidar-only (the real-time sim renders
# no camera then, so a loaded machine keeps up)
LIDAR_ONLY = ["planner.w_camera=0", "planner.w_lidar=1", "sim.t_max_s=60",
              "sim.speed_m_s=4.5", "planner.arrive_stopped=true"]


def udp_pair() -> tuple[str, str]:
    port = free_port()
    return f"udpin:127.0.0.1:{port}", f"udpout:127.0.0.1:{port}"


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_the_bridge_flies_the_pole_world_through_the_sim_autopilot(router_endpoint, tmp_path,
                                                                    autopilot):
    bridge_end, sim_end = udp_pair()
    with Procs(router_endpoint, tmp_path, LIDAR_ONLY) as procs:
        procs.start("lidar")
        procs.start("planner")
        # a whole mission: on the ground, disarmed; arm, take off, fly, land, disarm
        procs.start("mavlink", "--connection", bridge_end, "--arm", "--takeoff", "2",
                    "--land-on-arrival")
        sim = procs.start("sim", "--world", "pole", "--autopilot", autopilot, "--mavlink",
                          sim_end, "--start-landed", "--exit-after", "--result-json",
                          str(tmp_path / "r.json"))
        assert sim.wait(150) == 0, procs.log("sim")[-3000:] + procs.log("mavlink")[-3000:]
        procs.procs.pop("sim")
        log, sim_log = procs.log("mavlink"), procs.log("sim")
    record = json.loads((tmp_path / "r.json").read_text())
    result = record["result"]
    # success from the ground start means: arrived, then landed and disarmed at the goal
    assert result["outcome"] == "success"
    want = "OFFBOARD" if autopilot == "px4" else "GUIDED"
    assert f"autopilot: {autopilot}" in log and f"asking the autopilot for {want}" in log
    assert "arming" in log and "asking the autopilot to land" in log
    assert "armed" in sim_log and "landed: disarmed" in sim_log
    if autopilot == "ardupilot":
        assert "taking off to 2.0 m" in sim_log  # GUIDED needs NAV_TAKEOFF; PX4 climbs
    heights = [row[3] for row in record["trajectory"]]  # t, x, y, z, ...
    assert heights[0] < 0.5 and max(heights) > 1.5 and heights[-1] < 0.5
    # past the pole at speed, with room to spare
    assert result["min_clearance_m"] >= 0.3
    assert max(row[4] for row in record["trajectory"]) > 3.5


def test_planner_lost_then_bridge_lost(router_endpoint, tmp_path):
    bridge_end, sim_end = udp_pair()
    bus = Bus.open(load_config(overrides=[f"zenoh.connect={router_endpoint}"], env={}), "t")
    links: list[tuple[float, m.LinkStatus]] = []
    bus.subscribe(bus.keys.link, m.LinkStatus, lambda s, t: links.append((time.monotonic(), s)))
    states: list[m.VehicleState] = []
    bus.subscribe(bus.keys.state, m.VehicleState, lambda s, t: states.append(s))
    try:
        with Procs(router_endpoint, tmp_path, LIDAR_ONLY) as procs:
            procs.start("lidar")
            procs.start("planner")
            procs.start("mavlink", "--connection", bridge_end)
            procs.start("sim", "--world", "pole", "--autopilot", "px4", "--mavlink", sim_end)
            assert wait_for(lambda: states and states[-1].mode == "OFFBOARD", 60)
            time.sleep(1.0)
            # WHEN the planner dies: hold setpoints within 0.3 s, then the hold request
            killed = time.monotonic()
            procs.stop("planner", signal.SIGKILL)
            assert wait_for(lambda: any(s.link == "hold" for _, s in links), 5)
            t_hold = next(t for t, s in links if s.link == "hold" and t > killed)
            assert t_hold - killed <= 0.3 + 0.15  # the limit, plus one setpoint period
            assert wait_for(lambda: any(s.link == "lost" for _, s in links), 5)
            assert wait_for(lambda: states[-1].mode == "AUTO.LOITER", 5)
            # WHEN the bridge dies mid-stream the autopilot's offboard-loss failsafe acts
            procs.start("planner")
            goal = bus.publisher(bus.keys.goal)  # a new planner needs the goal again
            for _ in range(10):
                time.sleep(0.5)
                goal.put(m.Goal(time.time_ns(), 2, (30.0, 0.0, 2.0), 3.0, 1.0, (0.0, 0.0, 2.0)))
            assert wait_for(lambda: states[-1].mode == "OFFBOARD", 30)
            procs.stop("mavlink", signal.SIGKILL)
            assert wait_for(lambda: "offboard lost" in procs.log("sim"), 10)
            lost_after = float(re.search(r"offboard lost after ([0-9.]+) s",
                                         procs.log("sim")).group(1))
            assert 1.0 <= lost_after <= 1.0 + 0.1  # COM_OF_LOSS_T, one tick of slack
    finally:
        bus.close()


def test_a_recorded_log_replays_into_the_graph(router_endpoint, tmp_path):
    # GIVEN a telemetry log (written with pymavlink, as MAVProxy writes .tlog files)
    from pymavlink.dialects.v20 import common as mavlink2

    log = tmp_path / "flight.tlog"
    with log.open("wb") as f:
        class W:
            def write(self, b: bytes) -> None:
                f.write(int(time.time() * 1e6).to_bytes(8, "big") + b)

        tx = mavlink2.MAVLink(W(), srcSystem=1, srcComponent=1)
        for i in range(50):
            tx.heartbeat_send(2, 12, 129, 6 << 16, 4)
            tx.attitude_send(i * 20, 0.0, 0.0, 0.0, 0, 0, 0)
            tx.local_position_ned_send(i * 20, float(i), 0.0, -2.0, 1.0, 0.0, 0.0)
    bus = Bus.open(load_config(overrides=[f"zenoh.connect={router_endpoint}"], env={}), "t")
    got: list[m.VehicleState] = []
    bus.subscribe(bus.keys.state, m.VehicleState, lambda s, t: got.append(s))
    try:
        with Procs(router_endpoint, tmp_path) as procs:
            p = procs.start("mavlink", "--connection", str(log), "--replay", "--rate", "0")
            assert p.wait(30) == 0, procs.log("mavlink")
            procs.procs.pop("mavlink")
        # THEN its states came out in ENU, in order: north in NED is +y in ENU
        assert wait_for(lambda: len(got) >= 45, 5), (len(got), got[:2])
        ys = [s.position_enu_m[1] for s in got]
        assert ys == sorted(ys) and ys[-1] == pytest.approx(49.0)
        assert all(s.position_enu_m[2] == pytest.approx(2.0) for s in got)
        assert got[-1].mode == "OFFBOARD" and got[-1].armed
    finally:
        bus.close()


def _signed_link(port: int, key: bytes | None):
    """The autopilot's end of a UDP link, with a signing key or without."""
    from foam_common.mavlink_wire import mavutil

    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1,
                                      source_component=1)
    if key is not None:
        conn.setup_signing(key, sign_outgoing=True)
    return conn


def _heartbeats_from_the_bridge(conn, seconds: float) -> list:
    from foam_common.mavlink_wire import mavutil

    got, end = [], time.monotonic() + seconds
    last_hb = 0.0
    while time.monotonic() < end:
        if time.monotonic() - last_hb > 0.5:  # an autopilot's heartbeat opens the udpin side
            last_hb = time.monotonic()
            conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_QUADROTOR,
                                    mavutil.mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0)
        msg = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.2)
        if msg is not None and msg.get_srcComponent() == 191:
            got.append(msg)
    return got


def test_signing_the_bridge_signs_and_only_the_key_verifies(router_endpoint, tmp_path):
    # GIVEN a bridge with a signing key
    key = bytes(range(32))
    (tmp_path / "mavlink.key").write_text(key.hex())
    port = free_port()
    with Procs(router_endpoint, tmp_path) as procs:
        procs.start("mavlink", "--connection", f"udpin:127.0.0.1:{port}", "--set",
                    f"bridge.signing_key_file={tmp_path / 'mavlink.key'}")
        # THEN an autopilot with the key receives its messages signed, and verified
        right = _signed_link(port, key)
        got = _heartbeats_from_the_bridge(right, 4.0)
        assert got and all(msg.get_signed() for msg in got)
        assert "autopilot: px4" in procs.log("mavlink")  # our signed heartbeats got in
        right.close()
        # AND with another key none of them verifies
        wrong = _signed_link(port, bytes(32))
        assert _heartbeats_from_the_bridge(wrong, 3.0) == []
        wrong.close()


def test_a_bad_signing_key_file_stops_the_bridge_with_a_clear_error(tmp_path):
    from foam_common.manifests import console_script

    (tmp_path / "short.key").write_text("abcd")
    for path, why in ((tmp_path / "short.key", "64 hex digits"),
                      (tmp_path / "missing.key", "No such file")):
        out = subprocess.run([*console_script("mavlink"), "--set",
                              f"bridge.signing_key_file={path}"], capture_output=True, text=True,
                             timeout=60)
        assert out.returncode != 0 and why in out.stderr, out.stderr[-2000:]
        assert "Traceback" not in out.stderr


class _SerialAutopilot:
    """A PX4 on a serial port (a pty behind a udev-style symlink) that can be unplugged."""

    def __init__(self, link) -> None:
        import threading

        self.link = link
        self.stop = threading.Event()
        self.plug()

    def plug(self) -> None:
        import os
        import threading
        import tty

        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        self.link.unlink(missing_ok=True)
        self.link.symlink_to(os.ttyname(self.slave))
        self.stop.clear()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def unplug(self) -> None:
        import os

        self.stop.set()
        self.thread.join(2)
        os.close(self.master)
        os.close(self.slave)
        self.link.unlink(missing_ok=True)

    def _run(self) -> None:
        import os
        import select

        from foam_common.mavlink_wire import mavutil

        mav = mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        t0 = time.monotonic()
        while not self.stop.is_set():
            ms = int((time.monotonic() - t0) * 1000)
            try:
                os.write(self.master, mav.heartbeat_encode(
                    2, mavutil.mavlink.MAV_AUTOPILOT_PX4, 128, 6 << 16, 4).pack(mav))
                os.write(self.master, mav.local_position_ned_encode(ms, 1, 2, -2, 0, 0, 0)
                         .pack(mav))
                os.write(self.master, mav.attitude_encode(ms, 0, 0, 0, 0, 0, 0).pack(mav))
                if select.select([self.master], [], [], 0.0)[0]:
                    os.read(self.master, 4096)  # what the bridge sends: not checked here
            except OSError:
                return
            time.sleep(0.05)


def test_a_serial_autopilot_that_vanishes_is_reopened(router_endpoint, tmp_path):
    # GIVEN the bridge on a serial port with a PX4 behind it
    ap = _SerialAutopilot(tmp_path / "ttyTHS1")
    bus = Bus.open(load_config(overrides=[f"zenoh.connect={router_endpoint}"], env={}), "t")
    states: list[m.VehicleState] = []
    links: list[str] = []
    bus.subscribe(bus.keys.state, m.VehicleState, lambda s, t: states.append(s))
    bus.subscribe(bus.keys.link, m.LinkStatus, lambda s, t: links.append(s.link))
    try:
        with Procs(router_endpoint, tmp_path) as procs:
            p = procs.start("mavlink", "--connection", str(ap.link), "--baud", "921600")
            assert wait_for(lambda: len(states) > 10, 20), procs.log("mavlink")
            assert states[-1].position_enu_m == pytest.approx((2.0, 1.0, 2.0))
            # WHEN it is unplugged: THEN the bridge says so and keeps running
            ap.unplug()
            assert wait_for(lambda: "connecting" in links, 10), procs.log("mavlink")
            time.sleep(1.0)
            assert p.poll() is None, procs.log("mavlink")
            # AND when it is back, the state flows again
            n = len(states)
            ap.plug()
            assert wait_for(lambda: len(states) > n + 10, 20), procs.log("mavlink")
            assert "link lost" in procs.log("mavlink") and "Traceback" not in procs.log("mavlink")
    finally:
        bus.close()
        ap.stop.set()
