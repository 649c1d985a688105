"""The secured Zenoh network: a real router with deploy/zenoh/secure/router.json5 on loopback.

Mutual TLS with certificates from deploy/zenoh/make_certs.py, user/password logins, and
the access-control list: only the planner's commands reach the bridge, only the bridge's
(or the sim's) state reaches the planner, and a wrong password or a missing client
certificate cannot connect at all.
"""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from foam_common import messages as m
from foam_common.bus import Bus
from foam_common.config import load_config
from tests.conftest import REPO, free_port
from tests.integration.procs import wait_for

pytestmark = pytest.mark.integration

SECURE = REPO / "deploy" / "zenoh" / "secure"


@pytest.fixture(scope="module")
def secured(tmp_path_factory) -> dict:
    """Certificates and passwords made by the shipped script, the shipped configs pointed
    at them, and the router running as its own process (foam-router)."""
    root = tmp_path_factory.mktemp("zenoh")
    subprocess.run([sys.executable, str(REPO / "deploy" / "zenoh" / "make_certs.py"),
                    "--out", str(root)], check=True, capture_output=True)
    port = free_port()
    for name in ("router.json5", "client.json5"):
        text = (SECURE / name).read_text().replace("/etc/foam/zenoh", str(root))
        text = text.replace("tls/0.0.0.0:7447", f"tls/127.0.0.1:{port}")
        text = text.replace("tls/localhost:7447", f"tls/localhost:{port}")
        (root / name).write_text(text)
    with running_router(root, "router.json5"):
        yield {"root": root, "port": port}


@contextlib.contextmanager
def running_router(root: Path, config: str) -> Iterator[None]:
    """foam-router on ``root / config``, as its own process, until the block ends."""
    exe = Path(sys.executable).parent / "foam-router"
    with open(root / "router.log", "wb") as log:
        router = subprocess.Popen([str(exe), "--zenoh-config", str(root / config)],
                                  stdout=log, stderr=subprocess.STDOUT)
        time.sleep(1.5)
        assert router.poll() is None, (root / "router.log").read_text()
        try:
            yield
        finally:
            router.terminate()
            router.wait(10)


def login(secured: dict, user: str, password: str | None = None,
          client_config: Path | None = None, vehicle_id: str | None = None) -> Bus:
    root = secured["root"]
    pw_file = root / "passwords" / user
    if password is not None:
        pw_file = root / f"wrong-{user}"
        pw_file.write_text(password)
    vid = [f"vehicle_id={vehicle_id}"] if vehicle_id else []
    cfg = load_config(overrides=[
        f"zenoh.config_file={client_config or root / 'client.json5'}",
        f"zenoh.username={user}", f"zenoh.password_file={pw_file}", *vid], env={})
    return Bus.open(cfg, user)


def command(seq: int, speed: float) -> m.VelocityCommand:
    return m.VelocityCommand(stamp_ns=time.time_ns(), seq=seq, source_stamp_ns=time.time_ns(),
                             speed_m_s=speed, course_rad=0.0, yaw_rad=0.0, altitude_m=2.0,
                             hold=False)


def state(seq: int) -> m.VehicleState:
    return m.VehicleState(time.time_ns(), seq, (1.0, 2.0, 2.0), (0.0, 0.0, 0.0), 0.0, 0.0, 0.0,
                          0.0, True, "OFFBOARD")


def test_only_the_planner_commands_the_bridge(secured):
    bridge = login(secured, "mavlink")
    planner = login(secured, "planner")
    intruder = login(secured, "ground")  # authenticated, but not the planner
    got: list[m.VelocityCommand] = []
    try:
        bridge.subscribe(bridge.keys.command, m.VelocityCommand, lambda c, t: got.append(c))
        from_planner = planner.publisher(planner.keys.command)
        from_intruder = intruder.publisher(intruder.keys.command)
        time.sleep(1.0)
        for k in range(20):
            from_intruder.put(command(1000 + k, 9.0))  # the intruder's: 9 m/s
            from_planner.put(command(k, 1.0))
            time.sleep(0.05)
        assert wait_for(lambda: len(got) >= 15, 5)
        time.sleep(0.5)
        assert {c.speed_m_s for c in got} == {1.0}  # every one the planner's, none other
    finally:
        for b in (bridge, planner, intruder):
            b.close()


def test_only_the_bridge_and_sim_put_the_state(secured):
    planner = login(secured, "planner")
    bridge = login(secured, "mavlink")
    camera = login(secured, "camera")
    got: list[m.VehicleState] = []
    try:
        planner.subscribe(planner.keys.state, m.VehicleState, lambda s, t: got.append(s))
        pubs = {"mavlink": bridge.publisher(bridge.keys.state),
                "camera": camera.publisher(camera.keys.state)}
        time.sleep(1.0)
        for k in range(20):
            pubs["camera"].put(state(1000 + k))
            pubs["mavlink"].put(state(k))
            time.sleep(0.05)
        assert wait_for(lambda: len(got) >= 15, 5)
        time.sleep(0.5)
        assert all(s.seq < 1000 for s in got)
        # and everyone may still publish what their role is for: the camera its occupancy
        occ: list = []
        planner.subscribe(planner.keys.camera_occupancy, m.SectorOccupancy,
                          lambda o, t: occ.append(o))
        cam_pub = camera.publisher(camera.keys.camera_occupancy)
        time.sleep(1.0)
        sample = m.SectorOccupancy(1, 1, "camera", 1.57, (1.0,) + (0.0,) * 8, (False,) * 9,
                                   (5,) * 9, (float("inf"),) * 9, (float("inf"),) * 9)
        for _ in range(10):
            cam_pub.put(sample)
            time.sleep(0.05)
        assert wait_for(lambda: len(occ) >= 5, 5)
    finally:
        for b in (planner, bridge, camera):
            b.close()


def _open_in_child(setup: str) -> str:
    """Open a session from ``setup`` (code defining ``conf``) in a child process, where a
    refused one cannot retry forever; prints OPENED <routers> or REFUSED."""
    code = setup + (
        "conf.insert_json5('connect/timeout_ms', '3000')\n"
        "conf.insert_json5('connect/exit_on_failure', 'true')\n"
        "try:\n"
        "    s = zenoh.open(conf)\n"
        "    print('OPENED', len(list(s.info.routers_zid())))\n"
        "except Exception as e:\n"
        "    print('REFUSED', type(e).__name__)\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60, cwd=str(REPO))
    return proc.stdout + proc.stderr


def test_a_wrong_password_cannot_connect(secured):
    root = secured["root"]
    (root / "bad").write_text("not-the-password")
    setup = (
        "import zenoh\n"
        "from foam_common.bus import zenoh_config\n"
        "from foam_common.config import load_config\n"
        f"cfg = load_config(overrides=['zenoh.config_file={root / 'client.json5'}',\n"
        f"    'zenoh.username=planner', 'zenoh.password_file={root / 'bad'}'], env={{}}).zenoh\n"
        "conf = zenoh_config(cfg)\n")
    out = _open_in_child(setup)
    assert "REFUSED" in out or "OPENED 0" in out, out
    # the right password, same code path: connects to the router
    good = setup.replace(str(root / "bad"), str(root / "passwords" / "planner"))
    assert "OPENED 1" in _open_in_child(good)


def test_a_client_without_a_certificate_cannot_connect(secured):
    root = secured["root"]
    conf = {"mode": "client", "connect": {"endpoints": [f"tls/localhost:{secured['port']}"]},
            "transport": {"link": {"tls": {"root_ca_certificate": str(root / "certs/ca.pem")}}}}
    (root / "nocert.json5").write_text(json.dumps(conf))
    out = _open_in_child(
        "import zenoh, json\n"
        f"conf = zenoh.Config.from_file({str(root / 'nocert.json5')!r})\n"
        "conf.insert_json5('transport/auth/usrpwd/user', json.dumps('planner'))\n"
        f"conf.insert_json5('transport/auth/usrpwd/password', "
        f"json.dumps(open({str(root / 'passwords/planner')!r}).read()))\n")
    assert "REFUSED" in out or "OPENED 0" in out, out


# ---------------------------------------------------------------- a fleet's credentials


@pytest.fixture(scope="module")
def fleet_secured(tmp_path_factory) -> dict:
    """Two vehicles' users and the fleet router's access control, made by the shipped
    script from the manifests, the router running it."""
    root = tmp_path_factory.mktemp("fleet")
    subprocess.run([sys.executable, str(REPO / "deploy" / "zenoh" / "make_certs.py"),
                    "--out", str(root), "--vehicles", "uav1,uav2"], check=True,
                   capture_output=True)
    port = free_port()
    conf = (root / "fleet-router.json5").read_text()
    (root / "fleet-router.json5").write_text(conf.replace("tls/0.0.0.0:7447",
                                                          f"tls/127.0.0.1:{port}"))
    client = (SECURE / "client.json5").read_text().replace("/etc/foam/zenoh", str(root))
    (root / "client.json5").write_text(client.replace("tls/localhost:7447",
                                                      f"tls/localhost:{port}"))
    with running_router(root, "fleet-router.json5"):
        yield {"root": root, "port": port}


def test_a_vehicle_cannot_command_another_and_the_other_flies_on(fleet_secured):
    bridge1 = login(fleet_secured, "uav1-mavlink", vehicle_id="uav1")
    planner1 = login(fleet_secured, "uav1-planner", vehicle_id="uav1")
    # logged in, but as uav2's
    planner2 = login(fleet_secured, "uav2-planner", vehicle_id="uav2")
    got: list[m.VelocityCommand] = []
    try:
        bridge1.subscribe(bridge1.keys.command, m.VelocityCommand, lambda c, t: got.append(c))
        own = planner1.publisher(planner1.keys.command)
        hostile = planner2.publisher(bridge1.keys.command)  # uav2 on uav1's command key
        time.sleep(1.0)
        for k in range(20):
            hostile.put(command(1000 + k, 9.0))
            own.put(command(k, 1.0))
            time.sleep(0.05)
        # THEN every command uav1's bridge gets is its own planner's, and they keep coming
        assert wait_for(lambda: len(got) >= 15, 5)
        time.sleep(0.5)
        assert {c.speed_m_s for c in got} == {1.0}
        assert max(c.seq for c in got) >= 15
    finally:
        for b in (bridge1, planner1, planner2):
            b.close()


def test_the_ground_station_serves_perception_to_every_vehicle_and_commands_none(
        fleet_secured):
    ground = login(fleet_secured, "ground", vehicle_id="uav1")
    planners = {v: login(fleet_secured, f"{v}-planner", vehicle_id=v)
                for v in ("uav1", "uav2")}
    occ: dict[str, list] = {"uav1": [], "uav2": []}
    commands: list = []
    sample = m.SectorOccupancy(1, 1, "camera", 1.57, (1.0,) + (0.0,) * 8, (False,) * 9,
                               (5,) * 9, (float("inf"),) * 9, (float("inf"),) * 9)
    try:
        for v, p in planners.items():
            p.subscribe(p.keys.camera_occupancy, m.SectorOccupancy,
                        lambda o, t, v=v: occ[v].append(o))
        planners["uav2"].subscribe(planners["uav2"].keys.command, m.VelocityCommand,
                                   lambda c, t: commands.append(c))
        pubs = [ground.publisher(p.keys.camera_occupancy) for p in planners.values()]
        rogue = ground.publisher(planners["uav2"].keys.command)
        time.sleep(1.0)
        for _ in range(10):
            for pub in pubs:
                pub.put(sample)
            rogue.put(command(1, 9.0))
            time.sleep(0.05)
        assert wait_for(lambda: len(occ["uav1"]) >= 5 and len(occ["uav2"]) >= 5, 5)
        time.sleep(0.3)
        assert commands == []
    finally:
        for b in (ground, *planners.values()):
            b.close()
