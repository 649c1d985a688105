"""Seeing and replaying flights: foam-record over the real router and services, MCAP files
read back with the `mcap` library, deterministic lockstep replay into a fresh planner,
a killed recorder, bad files, and the live view read by a Foxglove WebSocket client."""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import msgpack
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from foam_common import messages as m
from foam_common.bus import Bus, live_services
from foam_common.codec import decode, encode
from foam_common.config import load_config
from tests.conftest import free_port
from tests.foxglove_client import FoxgloveClient
from tests.integration.procs import Procs, wait_for

pytestmark = pytest.mark.integration

FOAM = str(Path(sys.executable).parent / "foam")
VIEW_TOPICS = {"/camera/image", "/camera/annotations", "/lidar/scan", "/tf", "/vehicle/pose",
               "/planner/sectors", "/world", "/log", "/camera/occupancy", "/lidar/occupancy",
               "/planner/decision", "/planner/command", "/vehicle/state", "/vehicle/path"}


def fly(tmp_path: Path, endpoint: str, *extra: str,
        timeout: float = 180) -> subprocess.CompletedProcess:
    return subprocess.run([FOAM, "up", "--world", "pole", "--exit-after", "--listen", endpoint,
                           "--run-dir", str(tmp_path / "run"), *extra],
                          capture_output=True, text=True, timeout=timeout)


def channels(path: Path) -> dict[str, tuple[str, str, int]]:
    """topic -> (message encoding, schema name, messages) from the file's summary."""
    with open(path, "rb") as f:
        s = make_reader(f).get_summary()
    return {ch.topic: (ch.message_encoding, s.schemas[ch.schema_id].name if ch.schema_id else "",
                       s.statistics.channel_message_counts.get(cid, 0))
            for cid, ch in s.channels.items()}


def recorded(path: Path, key: str) -> list:
    with open(path, "rb") as f:
        return [decode(msg.data) for _, ch, msg in make_reader(f).iter_messages(topics=[key])]


@pytest.fixture(scope="module")
def lockstep_recording(tmp_path_factory) -> Path:
    """A lockstep episode over the services, recorded by foam-record."""
    tmp = tmp_path_factory.mktemp("rec")
    out = tmp / "pole.mcap"
    r = fly(tmp, f"tcp/127.0.0.1:{free_port()}", "--record", str(out))
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    return out


def test_a_recording_holds_every_envelope_and_the_foxglove_views(lockstep_recording):
    ch = channels(lockstep_recording)
    # the replayable truth: the envelopes on their keys
    for key in ("foam/uav1/sensor/camera/image", "foam/uav1/sensor/lidar/scan",
                "foam/uav1/perception/camera/occupancy", "foam/uav1/perception/lidar/occupancy",
                "foam/uav1/state", "foam/uav1/planner/command", "foam/uav1/planner/decision",
                "foam/uav1/mission/goal", "foam/sim/episode/result"):
        assert ch[key][0] == "msgpack" and ch[key][2] > 0, key
    assert ch["foam/uav1/state"][1] == "foam.VehicleState"
    # the views, with Foxglove's schemas
    assert set(ch) >= VIEW_TOPICS
    assert ch["/camera/image"][:2] == ("protobuf", "foxglove.CompressedImage")
    assert ch["/lidar/scan"][:2] == ("protobuf", "foxglove.LaserScan")
    assert ch["/tf"][1] == "foxglove.FrameTransforms"
    assert ch["/planner/sectors"][1] == ch["/world"][1] == "foxglove.SceneUpdate"
    assert ch["/log"][1] == "foxglove.Log"
    assert ch["/planner/decision"][0] == "json"
    # as many states viewed as recorded, and the episode's result is in it
    assert ch["/tf"][2] == ch["foam/uav1/state"][2]
    assert recorded(lockstep_recording, "foam/sim/episode/result")[0].outcome == "success"


def test_a_lockstep_replay_into_a_fresh_planner_reproduces_its_commands(lockstep_recording,
                                                                        tmp_path):
    # the commands decided on recorded states; one the planner's watchdog sent after the
    # last state (when the shutdown took longer than planner.state_timeout_s, under load)
    # is stamped by the wall clock and cannot be reproduced
    last_state_ns = recorded(lockstep_recording, "foam/uav1/state")[-1].stamp_ns
    want = [c for c in recorded(lockstep_recording, "foam/uav1/planner/command")
            if c.stamp_ns <= last_state_ns]
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    got: list[m.VelocityCommand] = []
    up = subprocess.Popen([FOAM, "up", "--services", "planner", "--listen", endpoint,
                           "--run-dir", str(tmp_path)], stdout=subprocess.DEVNULL,
                          stderr=subprocess.DEVNULL)
    try:
        cfg = load_config(None, [f"zenoh.connect={endpoint}"])
        time.sleep(1.0)
        with Bus.open(cfg, "t") as bus:
            bus.subscribe(bus.keys.command, m.VelocityCommand, lambda c, t: got.append(c))
            assert wait_for(lambda: "planner" in live_services(bus.session, bus.keys, 0.5), 20)
            r = subprocess.run([FOAM, "replay", str(lockstep_recording), "--lockstep", "--rate",
                                "0", "--connect", endpoint], capture_output=True, text=True,
                               timeout=180)
            assert r.returncode == 0, r.stdout + r.stderr
            assert wait_for(lambda: len(got) >= len(want), 10)
    finally:
        up.send_signal(signal.SIGTERM)
        up.wait(20)
    fields = ("stamp_ns", "source_stamp_ns", "speed_m_s", "course_rad", "yaw_rad", "altitude_m",
              "hold")
    assert len(want) > 100
    assert [tuple(getattr(c, f) for f in fields) for c in got[:len(want)]] == \
        [tuple(getattr(c, f) for f in fields) for c in want]
    # after the replay's last state the planner's watchdog holds the vehicle (stale state)
    assert all(c.hold or c.speed_m_s == 0.0 for c in got[len(want):])


def test_a_killed_recorder_leaves_a_readable_file(tmp_path, router_endpoint):
    out = tmp_path / "killed.mcap"
    with Procs(router_endpoint, tmp_path, ["record.chunk_kb=16"]) as procs:
        rec = procs.start("record", "--out", str(out))
        cfg = load_config(None, [f"zenoh.connect={router_endpoint}"])
        with Bus.open(cfg, "t") as bus:
            assert wait_for(lambda: "record" in live_services(bus.session, bus.keys, 0.5), 20), \
                procs.log("record")
            pub = bus.publisher(bus.keys.scan)
            time.sleep(0.5)
            for i in range(400):
                pub.put(m.LidarScan(time.time_ns(), i + 1, -math.pi, 2 * math.pi / 720, 40.0,
                                    np.full(720, 3.0 + i % 7, np.float32)))
                time.sleep(0.005)
            time.sleep(1.0)
            rec.send_signal(signal.SIGKILL)
            rec.wait(10)
        procs.procs.pop("record")
    r = subprocess.run([FOAM, "replay", str(out), "--rate", "0", "--mode", "peer", "--listen",
                        f"tcp/127.0.0.1:{free_port()}"], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "truncated or corrupt" in r.stdout and str(out) in r.stdout
    replayed = int(r.stdout.split("foam replay: ")[1].split()[0])
    assert 100 < replayed <= 400  # all but the last chunk


def test_a_corrupt_file_and_an_unknown_envelope_version(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap at all")
    peer = ["--mode", "peer", "--listen", f"tcp/127.0.0.1:{free_port()}"]
    r = subprocess.run([FOAM, "replay", str(bad), "--rate", "0", *peer], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and "invalid magic" in r.stdout.lower() and str(bad) in r.stdout
    # GIVEN a file with envelopes of this version and of an unknown one
    path = tmp_path / "mixed.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        ch = w.register_channel("foam/uav1/mission/goal", "msgpack", 0)
        good = encode(m.Goal(1, 1, (10.0, 0.0, 2.0), 3.0, 1.0, None))
        future = msgpack.packb({**msgpack.unpackb(good), "v": 99})
        for i, data in enumerate((good, future, good)):
            w.add_message(ch, log_time=i * 1000, data=data, publish_time=i * 1000)
        w.finish()
    r = subprocess.run([FOAM, "replay", str(path), "--rate", "0", *peer], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "2 messages" in r.stdout and "1 of an unknown envelope version skipped" in r.stdout


def test_the_live_view_serves_scan_and_image_to_a_foxglove_client(tmp_path):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    flight = threading.Thread(target=lambda: fly(tmp_path, endpoint, "--view", "--realtime",
                                                 "--set", f"record.port={port}"), daemon=True)
    flight.start()
    deadline = time.monotonic() + 60
    client = None
    while client is None and time.monotonic() < deadline:
        try:
            client = FoxgloveClient(f"ws://127.0.0.1:{port}")
        except OSError:
            time.sleep(0.3)
    assert client is not None, "the view never listened"
    try:
        client.wait_channels({"/lidar/scan", "/camera/image", "/planner/decision"})
        for topic in ("/lidar/scan", "/camera/image", "/planner/decision"):
            client.subscribe(topic)
        got = client.next_messages({"/lidar/scan", "/camera/image", "/planner/decision"})
    finally:
        client.close()
    scan, image, decision = got["/lidar/scan"], got["/camera/image"], got["/planner/decision"]
    assert scan.frame_id == "base_link" and len(scan.ranges) > 100
    assert scan.end_angle > scan.start_angle and max(scan.ranges) > 0
    frame = cv2.imdecode(np.frombuffer(image.data, np.uint8), cv2.IMREAD_GRAYSCALE)
    assert image.format == "jpeg" and frame.shape == (240, 320)
    assert decision["mode"] in m.PLANNER_MODES and len(decision["fused_occupancy"]) == 9
    flight.join(120)


def test_evaluate_records_the_failed_episodes_and_links_them(tmp_path):
    out = tmp_path / "eval"
    r = subprocess.run([FOAM, "evaluate", "--world", "pole", "--seeds", "1", "--planners",
                        "straight,foam", "--workers", "1", "--record", "failures", "--out",
                        str(out)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    files = sorted(p.name for p in (out / "recordings").iterdir())
    assert files == ["pole-4.5-straight-0.mcap"]  # the collision; the success left none
    assert "[pole-4.5-straight-0.mcap](recordings/pole-4.5-straight-0.mcap)" in \
        (out / "results.md").read_text()
    result = recorded(out / "recordings" / files[0], "foam/sim/episode/result")
    assert [x.outcome for x in result] == ["collision"]
    assert channels(out / "recordings" / files[0])["/world"][2] == 1  # the pole, drawn


def layout_topics(layout: dict) -> set[str]:
    """Every topic the layout's panels read."""
    out: set[str] = set()
    for panel in layout["configById"].values():
        mode = panel.get("imageMode", {})
        out |= {mode["imageTopic"]} if mode.get("imageTopic") else set()
        out |= set(mode.get("annotations", {}))
        out |= set(panel.get("topics", {}))
        out |= {p["value"].split(".")[0] for p in panel.get("paths", [])}
        for key in ("topicToRender", "topicPath"):
            if panel.get(key):
                out.add(panel[key].split(".")[0])
    return out


def test_the_foxglove_layout_reads_only_what_the_recorder_writes(lockstep_recording):
    import json

    layout = json.loads((Path(__file__).parents[2] / "deploy/foxglove/foam.json").read_text())
    topics = layout_topics(layout)
    assert {"/camera/image", "/lidar/scan", "/planner/sectors", "/vehicle/state"} <= topics
    assert topics <= set(channels(lockstep_recording))
    # every panel in the config is placed in the layout tree
    placed = json.dumps(layout["layout"])
    assert all(f'"{name}"' in placed for name in layout["configById"])
