"""The bus tools and episode control, as a user runs them."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from foam_common import messages as m
from foam_common.keys import SimKeys
from tests.conftest import free_port
from tests.integration.procs import Procs, wait_for

pytestmark = pytest.mark.integration
BIN = Path(sys.executable).parent


def test_router_goto_echo_and_status(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = subprocess.Popen([str(BIN / "foam"), "router", "--listen", endpoint],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert "listening on" in router.stdout.readline()
        session = ["--connect", endpoint]
        echo = subprocess.Popen([str(BIN / "foam"), "echo", "foam/uav1/mission/goal",
                                 "--count", "1", "--json", *session],
                                stdout=subprocess.PIPE, text=True)
        time.sleep(1.5)
        goto = subprocess.run([str(BIN / "foam"), "goto", "12", "-3", "--speed", "5",
                               *session], capture_output=True, text=True, timeout=30)
        assert goto.returncode == 0, goto.stderr
        out, _ = echo.communicate(timeout=30)
        msg = json.loads(out.strip().splitlines()[-1])
        assert msg["type"] == "Goal" and msg["position_enu_m"][:2] == [12.0, -3.0]
        assert msg["speed_m_s"] == 5.0
        bad = subprocess.run([str(BIN / "foam"), "goto", "nan", "0", *session],
                             capture_output=True, text=True, timeout=30)
        assert bad.returncode != 0 and "finite" in bad.stderr
        # a live service shows in `foam status` with its counters
        with Procs(endpoint, tmp_path) as procs:
            procs.start("lidar")
            ok = wait_for(lambda: "lidar" in subprocess.run(
                [str(BIN / "foam"), "status", *session], capture_output=True, text=True,
                timeout=30).stdout, 30, 0.5)
            assert ok
            st = subprocess.run([str(BIN / "foam"), "status", "--json", *session],
                                capture_output=True, text=True, timeout=30).stdout
            rows = [json.loads(line) for line in st.splitlines()]
            lidar = next(r for r in rows if r["service"] == "lidar")
            assert set(lidar["counters"]) >= {"received", "published", "dropped", "rejected"}
            assert lidar["config"]["lidar"]["d_max_m"] == 10.0
            assert lidar["manifest"] == "ok"  # it declares the keys of its manifest
            assert lidar["publishes"] == ["foam/uav1/perception/lidar/occupancy"]
    finally:
        router.send_signal(signal.SIGINT)
        router.wait(10)


@pytest.mark.parametrize("argv", [["echo", "foam/**", "--count", "1"], ["status"],
                                  ["goto", "1", "2"]])
def test_without_a_router_a_bus_tool_fails_in_one_line(argv):
    nobody = ["--connect", f"tcp/127.0.0.1:{free_port()}"]
    r = subprocess.run([str(BIN / "foam"), *argv, *nobody], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode != 0
    assert r.stderr.strip().count("\n") == 0, r.stderr  # one line, no traceback
    assert "cannot open a Zenoh client session" in r.stderr and "foam router" in r.stderr


@pytest.mark.parametrize("argv, says", [
    (["echo", "foam/**", "--count", "-1"], "--count: '-1': must be 0 or more"),
    (["echo", "foam/**", "--timeout", "nan"], "--timeout: 'nan': must be 0 or more"),
    (["goto", "1", "2", "--speed", "60"], "Goal.speed_m_s: 60.0 outside [0.0, 50.0]"),
])
def test_a_bad_argument_is_refused_before_the_bus_is_opened(argv, says):
    r = subprocess.run([str(BIN / "foam"), *argv], capture_output=True, text=True, timeout=30)
    assert r.returncode != 0 and says in r.stderr


def test_goto_flies_at_the_configured_speed_and_altitude_by_default(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = subprocess.Popen([str(BIN / "foam"), "router", "--listen", endpoint],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert "listening on" in router.stdout.readline()
        session = ["--connect", endpoint]
        echo = subprocess.Popen([str(BIN / "foam"), "echo", "foam/uav1/mission/goal",
                                 "--count", "1", "--json", *session],
                                stdout=subprocess.PIPE, text=True)
        time.sleep(1.5)
        conf = tmp_path / "foam.toml"
        conf.write_text("[planner]\nspeed_m_s = 6.5\naltitude_m = 3.5\n")
        goto = subprocess.run([str(BIN / "foam"), "goto", "5", "0", "--config", str(conf),
                               *session], capture_output=True, text=True, timeout=30)
        assert goto.returncode == 0, goto.stderr
        msg = json.loads(echo.communicate(timeout=30)[0].strip().splitlines()[-1])
        assert msg["speed_m_s"] == 6.5 and msg["position_enu_m"][2] == 3.5
    finally:
        router.send_signal(signal.SIGINT)
        router.wait(10)


def test_a_bad_config_stops_a_service_at_start_naming_the_field(router_endpoint):
    r = subprocess.run([str(BIN / "foam-planner"), "--connect", router_endpoint, "--set",
                        "planner.w_camera=2"], capture_output=True, text=True, timeout=30)
    assert r.returncode != 0
    assert "planner.w_camera = 2.0: must be in [0.0, 1.0]" in r.stderr


def test_episodes_are_reset_and_stopped_over_zenoh(router_endpoint, tmp_path):
    from foam_common.bus import Bus
    from foam_common.config import load_config

    bus = Bus.open(load_config(overrides=[f"zenoh.connect={router_endpoint}"], env={}), "t")
    results: list[m.EpisodeResult] = []
    bus.subscribe(SimKeys.episode_result, m.EpisodeResult, lambda r, t: results.append(r))
    ctl = bus.publisher(SimKeys.episode_control)
    try:
        with Procs(router_endpoint, tmp_path, ["sim.t_max_s=30"]) as procs:
            procs.start("lidar")
            procs.start("planner")
            procs.start("sim", "--world", "pole", "--realtime")
            assert wait_for(lambda: "sim" in _alive(bus), 30)
            time.sleep(2.0)
            ctl.put(m.EpisodeControl(0, 1, "stop", "", 0, 0.0, 2.0))
            assert wait_for(lambda: results, 20)
            assert results[0].outcome == "stopped" and results[0].world == "pole"
            ctl.put(m.EpisodeControl(0, 2, "reset", "town", 3, 3.0, 2.0))
            time.sleep(3.0)
            ctl.put(m.EpisodeControl(0, 3, "stop", "", 0, 0.0, 2.0))
            assert wait_for(lambda: len(results) >= 2, 30)
            assert results[1].world == "town" and results[1].world_seed == 3
            assert results[1].time_s > 0.5  # it flew for a while in real time
    finally:
        bus.close()


def _alive(bus) -> list[str]:
    from foam_common.bus import live_services

    return live_services(bus.session, bus.keys, 1.0)


@pytest.mark.slow
def test_foam_demo_flies_and_writes_its_summary(tmp_path):
    run_dir = tmp_path / "demo"
    r = subprocess.run([str(BIN / "foam"), "demo", "--world", "pole", "--listen",
                        f"tcp/127.0.0.1:{free_port()}", "--run-dir", str(run_dir)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert "FOAM demo: SUCCESS" in r.stdout
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["outcome"] == "success" and summary["world"] == "pole"
    assert (run_dir / "trajectory.png").stat().st_size > 10000
    for name in ("camera", "lidar", "planner", "sim"):  # every service ran as its own process
        assert f"{name} running" in (run_dir / f"{name}.log").read_text()


def test_a_router_that_cannot_start_says_why_in_one_line():
    # its port already taken (another router): the unit's journal gets one line, not a trace
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    first = subprocess.Popen([str(BIN / "foam-router"), "--listen", endpoint],
                             stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        assert first.stdout is not None and "listening" in first.stdout.readline()
        r = subprocess.run([str(BIN / "foam-router"), "--listen", endpoint],
                           capture_output=True, text=True, timeout=60)
    finally:
        first.send_signal(signal.SIGINT)
        first.wait(10)
    assert r.returncode != 0
    assert "Traceback" not in r.stderr, r.stderr
    assert r.stderr.strip().splitlines()[-1].startswith(
        f"foam router: cannot start a router on {endpoint}: ")
