"""The deployment files, kept honest without a Docker engine or systemd as PID 1.

docker-compose.yml is parsed and each service's command is run here, with the
environment compose would give it (the router's host name and the device paths mapped
onto loopback and a pty): the simulated mission's services come up against an embedded
router, pass the image's healthcheck command, fly, and stop cleanly on SIGTERM.
The systemd units are checked with ``systemd-analyze verify`` where the machine has it.
"""

from __future__ import annotations

import configparser
import os
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

try:
    import tomllib
except ImportError:  # Python 3.10
    import tomli as tomllib  # type: ignore[no-redef]

from foam_common import messages as m
from foam_common.bus import Bus
from foam_common.config import load_config
from tests.conftest import REPO, free_port
from tests.integration.procs import wait_for
from tests.rplidar_device import FakeRplidar

pytestmark = pytest.mark.integration

BIN = Path(sys.executable).parent
COMPOSE = yaml.safe_load((REPO / "docker-compose.yml").read_text())
SCRIPTS = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["scripts"]
SERVICES = {k: v for k, v in COMPOSE["services"].items() if k != "zenoh"}


def profile_services(profile: str) -> dict[str, dict]:
    """What ``COMPOSE_PROFILES=profile docker compose up`` starts (besides the router)."""
    return {k: v for k, v in SERVICES.items() if not v.get("profiles") or
            profile in v["profiles"]}


def host_path(container_path: str, service: dict) -> Path:
    """A path inside the container, through the service's bind mounts, on this machine."""
    for vol in service.get("volumes", []):
        src, dst = vol.split(":")[:2]
        if container_path == dst or container_path.startswith(dst.rstrip("/") + "/"):
            return (REPO / src).resolve() / container_path[len(dst):].lstrip("/")
    raise AssertionError(f"{container_path} is not inside any volume of the service")


def local_command(service: dict, endpoint: str, devices: dict[str, str],
                  udp_port: int) -> tuple[list[str], dict[str, str]]:
    """The service's command and environment as they run here."""
    argv = [str(BIN / service["command"][0])]
    mounts = [v.split(":")[1].rstrip("/") + "/" for v in service.get("volumes", [])]
    for a in service["command"][1:]:
        if any(a.startswith(dst) for dst in mounts):  # a path inside a bind mount
            a = str(host_path(a, service))
        a = devices.get(a, a)
        a = re.sub(r"^udpout:mavlink:\d+$", f"udpout:127.0.0.1:{udp_port}", a)
        a = re.sub(r"^udpin:0\.0\.0\.0:\d+$", f"udpin:127.0.0.1:{udp_port}", a)
        a = a.replace("serial:/dev/rplidar", f"serial:{devices.get('/dev/rplidar', '')}")
        argv.append(a)
    env = {**os.environ, **{k: str(v) for k, v in service["environment"].items()},
           "PYTHONUNBUFFERED": "1"}
    env["FOAM_ZENOH_CONNECT"] = env["FOAM_ZENOH_CONNECT"].replace("tcp/zenoh:7447", endpoint)
    return argv, env


# ---------------------------------------------------------------- the compose file


def test_the_router_is_the_official_image_with_a_healthcheck():
    z = COMPOSE["services"]["zenoh"]
    assert z["image"].startswith("eclipse/zenoh:")
    assert any(str(p).startswith("7447:7447") for p in z["ports"])
    assert "test" in z["healthcheck"]
    # its config is mounted from the repository and is the onboard router's
    cfg_arg = z["command"][z["command"].index("--config") + 1]
    assert host_path(cfg_arg, z).exists()
    assert "8000" in " ".join(z["healthcheck"]["test"])  # the REST plugin answers it


@pytest.mark.parametrize("name", sorted(SERVICES))
def test_every_service_is_a_real_script_with_valid_flags_and_config(name):
    s = SERVICES[name]
    assert s["depends_on"]["zenoh"]["condition"] == "service_healthy"
    assert s["restart"] == "on-failure" and s["stop_signal"] == "SIGTERM"
    assert s["command"][0] in SCRIPTS, f"{name}: {s['command'][0]} is not a console script"
    assert s["environment"]["FOAM_ZENOH_CONNECT"] == "tcp/zenoh:7447"
    # the image's healthcheck asks for the service by this name: it must be the real one
    assert s["environment"]["FOAM_SERVICE"] == s["command"][0].removeprefix("foam-")
    config = host_path(s["command"][s["command"].index("--config") + 1], s)
    assert config.exists()
    load_config(config, env={})
    devices = {d.split(":")[1]: "/dev/null" for d in s.get("devices", [])}
    argv, env = local_command(s, "tcp/127.0.0.1:7447", devices, 14550)
    # --check-config parses the flags and the mounted config exactly as the service would
    out = subprocess.run([*argv, "--check-config"], env=env, capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr


def test_profiles_sim_by_default_vehicle_with_devices():
    env = dict(line.split("=", 1) for line in (REPO / ".env").read_text().split())
    assert env == {"COMPOSE_PROJECT_NAME": "foam", "COMPOSE_PROFILES": "sim"}
    sim, vehicle = profile_services("sim"), profile_services("vehicle")
    assert {s["command"][0] for s in sim.values()} == {
        "foam-sim", "foam-camera", "foam-lidar", "foam-planner", "foam-mavlink"}
    assert {s["command"][0] for s in vehicle.values()} == {
        "foam-camera", "foam-lidar", "foam-planner", "foam-mavlink"}
    assert not any(s["command"][0] == "foam-sim" for s in vehicle.values())
    hw = {k: s for k, s in vehicle.items() if s.get("profiles")}
    assert all(s.get("devices") for s in hw.values())  # sensors and autopilot passed through
    assert all(s["image"] == "foam:latest" for s in hw.values())  # no sim extras onboard


def test_the_dockerfile_installs_the_project_as_a_non_root_user():
    text = (REPO / "deploy" / "docker" / "Dockerfile").read_text()
    # the official Python image by default; any Debian base by --build-arg BASE
    assert re.search(r"^ARG BASE=python:3\.\d+-slim$", text, re.M)
    assert re.search(r"^FROM \$\{BASE\}$", text, re.M)
    for src in re.findall(r"^COPY (\S+) ", text, re.M):
        assert (REPO / src).exists(), src
    assert re.search(r"^USER foam$", text, re.M)
    assert "HEALTHCHECK" in text and "foam status --require" in text
    ignore = (REPO / ".dockerignore").read_text().split()
    assert ".venv" in ignore and "runs" in ignore
    # nothing the image installs is kept out of the build context
    needed = {"pyproject.toml", "README.md", "foam_common", "services", "sim", "foam_cli",
              "deploy"}
    assert not needed & set(ignore)


def test_the_local_override_swaps_only_the_router():
    local = yaml.safe_load((REPO / "deploy" / "docker" / "compose.local.yml").read_text())
    assert set(local["services"]) == {"zenoh"}
    z = local["services"]["zenoh"]
    assert z["command"][0] in SCRIPTS and z["command"][0] == "foam-router"
    # the same mounted router configuration as the official image's
    official = COMPOSE["services"]["zenoh"]
    cfg = z["command"][z["command"].index("--zenoh-config") + 1]
    assert cfg == official["command"][official["command"].index("--config") + 1]
    assert z["image"] == COMPOSE["services"]["sim"]["image"]


def test_the_simulated_mission_runs_from_the_compose_commands(router_endpoint, tmp_path):
    # GIVEN every service of the default profile, started with its compose command
    udp_port = free_port()
    procs: dict[str, subprocess.Popen] = {}
    bus = Bus.open(load_config(overrides=[f"zenoh.connect={router_endpoint}"], env={}), "t")
    commands: list[m.VelocityCommand] = []
    states: list[m.VehicleState] = []
    bus.subscribe(bus.keys.command, m.VelocityCommand, lambda c, t: commands.append(c))
    bus.subscribe(bus.keys.state, m.VehicleState, lambda s, t: states.append(s))
    try:
        for name, s in profile_services("sim").items():
            argv, env = local_command(s, router_endpoint, {}, udp_port)
            log = open(tmp_path / f"{name}.log", "wb")  # noqa: SIM115
            procs[name] = subprocess.Popen(argv, env=env, stdout=log, stderr=subprocess.STDOUT)
        # THEN each passes the image's healthcheck command, with the compose environment
        for name, s in profile_services("sim").items():
            _, env = local_command(s, router_endpoint, {}, udp_port)

            def healthy(env=env) -> bool:
                return subprocess.run(
                    [str(BIN / "foam"), "status", "--require", env["FOAM_SERVICE"],
                     "--timeout", "3"], env=env, capture_output=True).returncode == 0

            assert wait_for(healthy, 60, 1.0), (tmp_path / f"{name}.log").read_text()[-3000:]
        # AND the mission flies: the bridge streams the sim's state, the planner commands
        assert wait_for(lambda: len(commands) > 20 and len(states) > 20, 60)
        assert any(c.speed_m_s > 0.5 for c in commands)
        # PX4 offboard while it flies (the faster planner can arrive before the services are
        # all checked healthy; what the autopilot does after arrival is not under test here)
        # (the bridge asks for it after 1.2 s of streaming; the heartbeat tells at 1 Hz)
        assert wait_for(lambda: any(st.mode == "OFFBOARD" for st in states), 20), \
            sorted({st.mode for st in states})
    finally:
        bus.close()
        # AND every service stops cleanly on SIGTERM within compose's grace period
        grace = 10
        for p in procs.values():
            p.send_signal(signal.SIGTERM)
        codes = {}
        for name, p in procs.items():
            try:
                codes[name] = p.wait(grace)
            except subprocess.TimeoutExpired:
                p.kill()
                codes[name] = "killed"
    assert set(codes.values()) == {0}, codes


def test_the_vehicle_lidar_runs_its_compose_command_on_a_serial_port(router_endpoint, tmp_path):
    s = SERVICES["lidar-vehicle"]
    dev = FakeRplidar(tmp_path / "ttyUSB0")
    bus = Bus.open(load_config(overrides=[f"zenoh.connect={router_endpoint}"], env={}), "t")
    scans: list[m.LidarScan] = []
    bus.subscribe(bus.keys.scan, m.LidarScan, lambda x, t: scans.append(x))
    argv, env = local_command(s, router_endpoint, {"/dev/rplidar": str(dev.link)}, 0)
    p = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        assert wait_for(lambda: len(scans) >= 3, 30)
    finally:
        p.send_signal(signal.SIGTERM)
        assert p.wait(10) == 0
        bus.close()
        dev.close()


# ---------------------------------------------------------------- systemd on the Jetson

JETSON = REPO / "deploy" / "jetson"


def unit(name: str) -> configparser.ConfigParser:
    cp = configparser.ConfigParser(strict=False, interpolation=None)
    cp.optionxform = str  # type: ignore[assignment,method-assign]
    cp.read(JETSON / name)
    return cp


@pytest.mark.parametrize("name", ["foam@.service", "foam-router.service"])
def test_units_are_watched_notify_services_running_real_commands(name):
    u = unit(name)
    svc = u["Service"]
    assert svc["Type"] == "notify" and int(svc["WatchdogSec"]) >= 2
    assert svc["Restart"] == "on-failure" and svc["KillSignal"] == "SIGTERM"
    exe = svc["ExecStart"].split()[0]
    assert exe.startswith("/opt/foam/venv/bin/")
    script = Path(exe).name
    if "%i" in script:
        wanted = [w for w in unit("foam.target")["Unit"]["Wants"].split() if "@" in w]
        for instance in wanted:
            assert script.replace("%i", instance.split("@")[1].split(".")[0]) in SCRIPTS
    else:
        assert script in SCRIPTS
    installed = {"/etc/foam/foam.toml": "deploy/config/vehicle.toml",
                 "/etc/foam/zenoh/router.json5": "deploy/zenoh/router.json5"}
    for arg in svc["ExecStart"].split()[1:]:
        if arg.startswith("/etc/foam/"):  # install.sh puts it there from this file
            assert (REPO / installed[arg]).exists()
            assert installed[arg] in (JETSON / "install.sh").read_text()


def test_a_router_that_failed_to_start_does_not_keep_the_services_down():
    # with Requires= a router start that fails (once, at boot) fails every service's start
    # job for good, and systemd's restart of the router brings none of them back (seen on
    # the emulated Jetson, make jetson-test); the services reconnect to a router by themselves
    u = unit("foam@.service")["Unit"]
    assert "foam-router.service" in u["Wants"].split()
    assert "foam-router.service" in u["After"].split()
    assert "foam-router.service" not in u.get("Requires", "").split()
    assert "foam-router.service" not in u.get("BindsTo", "").split()


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="no systemd-analyze")
def test_systemd_analyze_verifies_the_units(tmp_path):
    # the units as installed, with ExecStart pointing at this machine's scripts
    for name in ("foam@.service", "foam-router.service", "foam.target"):
        text = (JETSON / name).read_text().replace("/opt/foam/venv/bin/", f"{BIN}/")
        (tmp_path / name).write_text(text)
    inst = tmp_path / "foam@planner.service"
    inst.write_text((tmp_path / "foam@.service").read_text())
    out = subprocess.run(["systemd-analyze", "verify", "--man=no", str(inst),
                          str(tmp_path / "foam-router.service")], capture_output=True, text=True,
                         cwd=tmp_path, timeout=60)
    errors = [line for line in (out.stdout + out.stderr).splitlines()
              if "foam" in line and "Documentation" not in line and "mdash" not in line]
    assert not [e for e in errors if "not executable" in e or "Unknown" in e or
                "Failed" in e or "bad" in e.lower()], "\n".join(errors)


def test_install_script_stages_a_working_tree(tmp_path):
    # DESTDIR stages everything without touching the system (no user, systemctl, udevadm);
    # --no-deps keeps it quick: the dependencies are pip's business, not the script's
    root = tmp_path / "root"
    out = subprocess.run(["bash", str(JETSON / "install.sh")], capture_output=True, text=True,
                         env={**os.environ, "DESTDIR": str(root), "PIP_ARGS": "--no-deps",
                              "PYTHON": sys.executable}, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    for unit_file in ("foam@.service", "foam-router.service", "foam.target"):
        assert (root / "etc/systemd/system" / unit_file).read_text() == \
            (JETSON / unit_file).read_text()
    assert (root / "etc/udev/rules.d/99-foam.rules").exists()
    load_config(root / "etc/foam/foam.toml", env={})  # the example vehicle config loads
    # every command the units and the target start exists in the staged venv
    bins = root / "opt/foam/venv/bin"
    wanted = [w.split("@")[1].split(".")[0]
              for w in unit("foam.target")["Unit"]["Wants"].split() if "@" in w]
    for name in [*wanted, "router"]:
        assert (bins / f"foam-{name}").exists(), name
    # an edited config survives a second run
    (root / "etc/foam/foam.toml").write_text('vehicle_id = "mine"\n')
    subprocess.run(["bash", str(JETSON / "install.sh")], check=True, capture_output=True,
                   env={**os.environ, "DESTDIR": str(root), "PIP_ARGS": "--no-deps",
                        "PYTHON": sys.executable}, timeout=300)
    assert (root / "etc/foam/foam.toml").read_text() == 'vehicle_id = "mine"\n'
    assert "[sim" not in (JETSON / "install.sh").read_text()  # no sim extras on the vehicle
