"""End-to-end latency through the real services, and the bare Zenoh hop.

    python benchmarks/latency.py [--json PATH] [--seconds 60]

An embedded router runs in this process; foam-camera, foam-lidar and foam-planner run as
their own processes. This process plays the drivers: 640x480 images at 30 Hz, each with a
lidar scan of the same stamp (a command carries the stamp of its *oldest* input, so the
scan must not be older than the image), and vehicle states at 100 Hz (an autopilot's
rate), all wall-clock stamped. The vehicle flies as its states say, 4 m/s down a 4 m lane
of a jittered 5 m forest, and each scan is cast from where it is (a vehicle whose state
never moves is stalled to the planner, which then escapes: ``benchmarks/perception.py``
gives the escape's own cost).

- ``e2e_ms_p50`` / ``e2e_ms_p99``: image stamp -> the first VelocityCommand whose
  perception includes that image (its ``source_stamp_ns`` reaches the image stamp),
  measured at a subscriber here, with ``planner.decide_on = any`` (the vehicle's setting).
- ``zenoh_hop_ms_p50`` / ``p99``: one 307 kB image put -> delivered, through the router
  (client -> router -> client), against ``inproc_ms`` for the same encode + decode in one
  process.
- ``command_age_ms_max``: the oldest perception behind any command.
- ``cpu_cores_camera`` / ``_lidar`` / ``_planner``: each service's CPU seconds per second
  of the run (start-up excluded).
- ``state_e2e_ms_p50`` / ``p99``: the same with ``planner.decide_on = state`` (the planner
  decides only on the next vehicle state, the lockstep behaviour), run after the default
  (``any``: also on each new occupancy); ``e2e_p50_ratio_vs_state`` compares them.
- ``rec_e2e_ms_p50`` / ``p99`` (``--recorder``): the same end to end with foam-record
  writing every message (images included) to an MCAP file beside the services, run after
  the plain one; ``rec_e2e_p50_ratio`` is the recorder's cost on the flight path.
- ``bridge_ms_p50`` / ``p99``: a VelocityCommand published -> the matching
  SET_POSITION_TARGET_LOCAL_NED bytes on the MAVLink link, with foam-mavlink between a
  Zenoh publisher here and a stand-in autopilot here (heartbeats and telemetry on UDP).
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
from report import percentile, report

from foam_common import messages as m
from foam_common.bus import Bus, open_session, router_config
from foam_common.codec import decode, encode
from foam_common.config import load_config

W, H = 640, 480
SERVICES = ("camera", "lidar", "planner")
SPEED_M_S = 4.0
BEAMS = 920  # an RPLIDAR S1's turn
RANGE_MAX_M = 40.0


class LaneForest:
    """Trunks on a jittered 5 m grid either side of a 4 m lane along +x; 2-D scans cast
    from a point on the lane."""

    def __init__(self, length_m: float, seed: int = 0) -> None:
        rng = np.random.default_rng(seed)
        gx, gy = np.meshgrid(np.arange(-20.0, length_m + RANGE_MAX_M, 5.0),
                             np.arange(-20.0, 21.0, 5.0))
        trunks = np.stack([gx.ravel(), gy.ravel()], 1) + rng.uniform(-2.5, 2.5, (gx.size, 2))
        self.trunks = trunks[np.abs(trunks[:, 1]) > 2.0]
        self.radii = rng.uniform(0.15, 0.4, len(self.trunks))
        bearings = -math.pi + np.arange(BEAMS) * (2 * math.pi / BEAMS)
        self.dirs = np.stack([np.cos(bearings), np.sin(bearings)], 1)

    def scan(self, x_m: float) -> np.ndarray:
        c = self.trunks - np.array([x_m, 0.0])
        d = np.hypot(c[:, 0], c[:, 1])
        near = (d < RANGE_MAX_M) & (d > self.radii)
        c, d, r = c[near], d[near], self.radii[near]
        # the beams each trunk's silhouette spans, then each such beam's hit
        inc = 2 * math.pi / BEAMS
        centre, half = np.arctan2(c[:, 1], c[:, 0]) + math.pi, np.arcsin(r / d)
        lo = np.ceil((centre - half) / inc).astype(np.int64)
        count = np.maximum(np.floor((centre + half) / inc).astype(np.int64) - lo + 1, 0)
        trunk = np.repeat(np.arange(len(c)), count)
        beam = (lo[trunk] + np.arange(len(trunk)) - np.repeat(np.cumsum(count) - count, count)) \
            % BEAMS
        along = (self.dirs[beam] * c[trunk]).sum(axis=1)
        perp2 = d[trunk] ** 2 - along**2
        hit = (along > 0) & (perp2 < r[trunk] ** 2)
        ranges = np.full(BEAMS, np.inf)
        np.minimum.at(ranges, beam[hit], along[hit] - np.sqrt(r[trunk][hit] ** 2 - perp2[hit]))
        return ranges.astype(np.float32)

def zenoh_hop(endpoint: str, n: int = 300) -> dict:
    cfg = load_config(overrides=[f"zenoh.connect={endpoint}"], env={})
    a, b = Bus.open(cfg, "hop-a"), Bus.open(cfg, "hop-b")
    img = m.Image(0, 0, W, H, "mono8", bytes(W * H), math.pi / 2)
    got: dict[int, float] = {}
    ev = threading.Event()

    def on(msg: m.Image, _t: int) -> None:
        got[msg.seq] = time.perf_counter()
        ev.set()

    b.subscribe("bench/hop", m.Image, on)
    pub = a.publisher("bench/hop")
    time.sleep(0.5)
    hops = []
    for i in range(1, n + 1):
        ev.clear()
        t0 = time.perf_counter()
        pub.put(m.Image(0, i, W, H, "mono8", img.data, img.hfov_rad))
        if ev.wait(1.0) and i in got:
            hops.append((got[i] - t0) * 1e3)
    inproc = []
    for i in range(n):
        t0 = time.perf_counter()
        decode(encode(m.Image(0, i, W, H, "mono8", img.data, img.hfov_rad)))
        inproc.append((time.perf_counter() - t0) * 1e3)
    a.close()
    b.close()
    return {"zenoh_hop_ms_p50": percentile(hops, 50), "zenoh_hop_ms_p99": percentile(hops, 99),
            "inproc_ms_p50": percentile(inproc, 50), "image_bytes": len(encode(img))}


def cpu_s(pid: int) -> float:
    """A process's CPU seconds so far (user + system), from /proc (Linux); NaN elsewhere."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return float("nan")
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def end_to_end(endpoint: str, seconds: float, record_to: str | None = None,
               decide_on: str = "any") -> dict:
    env = {**os.environ, "FOAM_ZENOH_MODE": "client", "FOAM_ZENOH_CONNECT": endpoint}
    bindir = Path(sys.executable).parent
    procs = [subprocess.Popen([str(bindir / f"foam-{s}"), "--log-level", "WARNING", "--set",
                               f"planner.decide_on={decide_on}"], env=env)
             for s in SERVICES]
    if record_to:
        procs.append(subprocess.Popen([str(bindir / "foam-record"), "--out", record_to,
                                       "--log-level", "WARNING"], env=env))
    cfg = load_config(overrides=[f"zenoh.connect={endpoint}"], env={})
    bus = Bus.open(cfg, "bench")
    k = bus.keys
    image_sent: dict[int, float] = {}
    e2e: list[float] = []
    camera_leg: list[float] = []
    planner_leg: list[float] = []
    ages: list[float] = []
    lock = threading.Lock()
    pending = []

    def on_command(c: m.VelocityCommand, arrived: int) -> None:
        with lock:
            ages.append((arrived - c.source_stamp_ns) / 1e6)
            for stamp in list(pending):
                if c.source_stamp_ns >= stamp:
                    e2e.append((arrived - stamp) / 1e6)
                    pending.remove(stamp)
                    if stamp in occupancy_at:  # the two legs: camera, then planner
                        camera_leg.append((occupancy_at[stamp] - stamp) / 1e6)
                        planner_leg.append((arrived - occupancy_at[stamp]) / 1e6)

    occupancy_at: dict[int, int] = {}  # image stamp -> its camera occupancy's arrival here

    def on_occupancy(o: m.SectorOccupancy, arrived: int) -> None:
        with lock:
            occupancy_at.setdefault(o.stamp_ns, arrived)

    bus.subscribe(k.command, m.VelocityCommand, on_command)
    bus.subscribe(k.camera_occupancy, m.SectorOccupancy, on_occupancy)
    pubs = {key: bus.publisher(key) for key in (k.image, k.scan, k.state, k.goal)}
    time.sleep(3.0)  # the services start and their routes form
    rng = np.random.default_rng(0)
    base = (rng.random((H // 8 + 20, W // 8 + 20)) * 255).astype(np.uint8)
    import cv2

    base = cv2.resize(base, ((W // 8 + 20) * 8, (H // 8 + 20) * 8),
                      interpolation=cv2.INTER_NEAREST)
    forest = LaneForest(SPEED_M_S * seconds)
    pubs[k.goal].put(m.Goal(time.time_ns(), 1, (1e5, 0.0, 2.0), 4.5, 1.0, None))
    start = time.monotonic()
    cpu_start = [cpu_s(p.pid) for p in procs]
    next_img = next_state = start
    seq = 0
    while time.monotonic() - start < seconds:
        now = time.monotonic()
        x_m = SPEED_M_S * (now - start)
        if now >= next_state:
            next_state += 0.01
            seq += 1
            pubs[k.state].put(m.VehicleState(time.time_ns(), seq, (x_m, 0.0, 2.0),
                                             (SPEED_M_S, 0.0, 0.0), 0.0, 0.0, 0.0, 0.0, True,
                                             "X"))
        if now >= next_img:
            next_img += 1 / 30
            off = int((now - start) * 60) % 80
            frame = np.ascontiguousarray(base[off:off + H, off:off + W])
            ranges = forest.scan(x_m)
            stamp = time.time_ns()
            with lock:
                pending.append(stamp)
            pubs[k.image].put(m.Image(stamp, seq, W, H, "mono8", frame.tobytes(),
                                      math.pi / 2))
            pubs[k.scan].put(m.LidarScan(stamp, seq, -math.pi, 2 * math.pi / BEAMS,
                                         RANGE_MAX_M, ranges))
            image_sent[stamp] = now
        time.sleep(max(0.0, min(next_state, next_img) - time.monotonic()))
    time.sleep(0.5)
    flown_s = time.monotonic() - start
    cpu = {f"cpu_cores_{name}": round((cpu_s(p.pid) - c0) / flown_s, 3)
           for name, p, c0 in zip(SERVICES, procs[:len(SERVICES)], cpu_start[:len(SERVICES)],
                                  strict=True)}
    bus.close()
    for p in procs:
        p.terminate()
    for p in procs:
        p.wait(10)
    return {"e2e_ms_p50": percentile(e2e, 50), "e2e_ms_p99": percentile(e2e, 99),
            "e2e_samples": len(e2e), "images_sent": len(image_sent),
            # image stamp -> its occupancy here (hop in, decode, perception, encode, hop
            # out); that occupancy here -> the command (planner hop in, decision, hop out)
            "camera_leg_ms_p50": percentile(camera_leg, 50),
            "planner_leg_ms_p50": percentile(planner_leg, 50),
            "command_age_ms_max": round(max(ages), 3) if ages else float("nan"), **cpu}


def bridge(endpoint: str, n: int = 300) -> dict:
    from foam_common.mavlink_wire import mavutil

    port = 14000 + os.getpid() % 1000
    env = {**os.environ, "FOAM_ZENOH_MODE": "client", "FOAM_ZENOH_CONNECT": endpoint}
    proc = subprocess.Popen([str(Path(sys.executable).parent / "foam-mavlink"), "--connection",
                             f"udpin:127.0.0.1:{port}", "--log-level", "WARNING"], env=env)
    ap = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1,
                                    source_component=1)
    cfg = load_config(overrides=[f"zenoh.connect={endpoint}"], env={})
    bus = Bus.open(cfg, "bench-bridge")
    pub = bus.publisher(bus.keys.command)
    sent: dict[int, float] = {}
    lat: list[float] = []
    t_end = time.monotonic() + 3.0
    while time.monotonic() < t_end:  # be an autopilot the bridge can find
        ap.mav.heartbeat_send(2, 12, 129, 6 << 16, 4)
        ap.mav.attitude_send(0, 0, 0, 0, 0, 0, 0)
        ap.mav.local_position_ned_send(0, 0, 0, -2, 0, 0, 0)
        ap.recv_match(blocking=False)
        time.sleep(0.05)
    for i in range(n):
        speed = 1.0 + i * 0.01  # the speed tags the command
        ap.mav.local_position_ned_send(0, 0, 0, -2, 0, 0, 0)
        sent[i] = time.perf_counter()
        pub.put(m.VelocityCommand(time.time_ns(), i, time.time_ns(), speed, 0.0, 0.0, 2.0,
                                  False))
        deadline = time.perf_counter() + 0.2
        while time.perf_counter() < deadline:
            msg = ap.recv_match(type="SET_POSITION_TARGET_LOCAL_NED", blocking=True,
                                timeout=0.05)
            if msg is not None and abs(math.hypot(msg.vx, msg.vy) - speed) < 0.004:
                lat.append((time.perf_counter() - sent[i]) * 1e3)
                break
        if i % 10 == 0:
            ap.mav.heartbeat_send(2, 12, 129, 6 << 16, 4)
        time.sleep(0.02)
    bus.close()
    proc.terminate()
    proc.wait(10)
    ap.close()
    return {"bridge_ms_p50": percentile(lat, 50), "bridge_ms_p99": percentile(lat, 99),
            "bridge_samples": len(lat)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--json")
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--endpoint", default="tcp/127.0.0.1:17999")
    p.add_argument("--recorder", action="store_true",
                   help="also run end to end with foam-record writing everything")
    args = p.parse_args()
    router = open_session(router_config([args.endpoint]))
    try:
        out = {**zenoh_hop(args.endpoint), **end_to_end(args.endpoint, args.seconds),
               **bridge(args.endpoint)}
        # the old path beside it: decide only on the next vehicle state
        on_state = end_to_end(args.endpoint, args.seconds, decide_on="state")
        out.update({f"state_{k}": v for k, v in on_state.items()})
        out["e2e_p50_ratio_vs_state"] = round(out["e2e_ms_p50"] / on_state["e2e_ms_p50"], 3)
        if args.recorder:
            import tempfile

            with tempfile.TemporaryDirectory() as tmp:
                rec = end_to_end(args.endpoint, args.seconds, f"{tmp}/bench.mcap")
            out.update({f"rec_{k}": v for k, v in rec.items()})
            out["rec_e2e_p50_ratio"] = round(rec["e2e_ms_p50"] / out["e2e_ms_p50"], 3)
    finally:
        router.close()
    report(out, args.json)


if __name__ == "__main__":
    main()
