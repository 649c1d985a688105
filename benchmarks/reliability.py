"""Reliability in figures: malformed input at volume, and a flood against the secured router.

    python benchmarks/reliability.py fuzz  [--per-key 100000] [--json PATH]
    python benchmarks/reliability.py flood [--seconds 60] [--rate 10000] [--json PATH]
    python benchmarks/reliability.py soak  [--minutes 10] [--json PATH]
    python benchmarks/reliability.py kill  [--json PATH]
    python benchmarks/reliability.py faults [--json PATH]

**fuzz**: the camera, lidar, planner and MAVLink bridge run as their own processes on an
embedded router, the bridge linked over UDP to the sim's MAVLink autopilot (a thread here).
Every input key of every service gets ``--per-key`` malformed payloads (random bytes,
truncated and over-long msgpack, wrong types, unknown versions and type names, NaN and
+-inf, huge and negative lengths, arrays whose lengths disagree), mixed with valid traffic
(a goal, states at 100 Hz, occupancies and scans at 10 Hz), put with congestion control
BLOCK so that none is lost on the way. Figures: per service the malformed payloads that
reached it against those it counted as rejected, the valid messages it still took, peak RSS,
whether it is still alive; every setpoint on the MAVLink wire checked finite and inside the
envelope. Stamps far in the past and future are not malformed (sim time starts at 0; a
consumer judges age by its own clock) and are sent as valid-but-odd traffic: what they
produce must still stay inside the envelope.

**flood**: the secured router (deploy/zenoh/secure: mutual TLS, passwords, ACL) with the
bridge (user ``mavlink``) and a planner stand-in (user ``planner``, commands at 30 Hz);
an authenticated non-planner client (user ``camera``) puts commands at ``--rate`` for
``--seconds``, and a client with a wrong password tries to connect. Figures: commands of the
flood that reached the bridge (goal 0), the planner's commands that did, the bridge's
setpoint period p50/p99 on the wire during the flood against before it.

**soak**: ``foam up --autopilot px4`` (router, camera, lidar, planner, bridge, the sim
playing PX4 over MAVLink in real time) for ``--minutes``, a new forest episode started each
time one ends. Figures: episodes and their outcomes, each service's RSS after the first
minute and at the end (and the growth of its anonymous pages alone, ``RssAnon``: the
library code paged in and the shared memory mapped are not the process's own), the
oldest command seen on the bus per minute, the sim's command latency p99 in the first and
the last episode, and the services' rejected / dropped / handler-error counters.

**faults**: the same real-time flight (forest seed 1, PX4 and ArduPilot) with one fault
each: the camera frozen, the lidar reading all 0 or all range_max from 3 s (sim.faults),
the autopilot refusing OFFBOARD/GUIDED, the MAVLink link through a lossy relay on
loopback (10 % and 30 % of the packets dropped each way, or 200 ms added each way), and
the Zenoh router (``foam-router``, ``foam up --router``) killed with SIGKILL at 3 s and
started again 1 s later. Figures: the outcome, the closest approach, what the vehicle did
and how fast (to the reduced speed cap, to the link streaming again, the autopilot's own
failsafes seen in the sim's log).

A soak, kill or fault flight that did not succeed keeps its services' logs in the folder
its row names (``logs``); the others' folders are removed.
"""

from __future__ import annotations

import argparse
import math
import os
import random
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import msgpack
import numpy as np
import zenoh
from report import report

from foam_common import messages as m
from foam_common.bus import Bus, open_session, query_status, router_config
from foam_common.codec import encode
from foam_common.config import load_config
from foam_common.runtime import CLOCK_OFFSET_FILE_ENV
from sim.autopilot import AutopilotThread

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


# ---------------------------------------------------------------- malformed payloads


def valid_samples(now_ns: int) -> dict[str, bytes]:
    """One valid envelope per message type, the seeds the malformed ones are made from."""
    n = 9
    occ = m.SectorOccupancy(now_ns, 1, "lidar", math.pi / 2, (1 / n,) * n, (False,) * n,
                            (0,) * n, (5.0,) * n, (5.0,) * n)
    return {
        "VehicleState": encode(m.VehicleState(now_ns, 1, (0.0, 0.0, 2.0), (1.0, 0.0, 0.0), 0.0,
                                              0.0, 0.0, 0.0, True, "OFFBOARD")),
        "LidarScan": encode(m.LidarScan(now_ns, 1, -math.pi, 2 * math.pi / 360, 40.0,
                                        np.full(360, 8.0, np.float32))),
        "Image": encode(m.Image(now_ns, 1, 64, 48, "mono8", bytes(64 * 48), math.pi / 2)),
        "SectorOccupancy": encode(occ),
        "Goal": encode(m.Goal(now_ns, 1, (30.0, 0.0, 2.0), 3.0, 1.0, None)),
        "VelocityCommand": encode(m.VelocityCommand(now_ns, 1, now_ns, 2.0, 0.0, 0.0, 2.0,
                                                    False)),
        "PlannerDecision": encode(m.PlannerDecision(now_ns, 1, now_ns, (0.1,) * n,
                                                    (False,) * n, 4, 4, "cruise", "fused",
                                                    3.0, 10.0, "x", True)),
    }


def malformed(rng: random.Random, seed: bytes) -> bytes:
    """One malformed payload derived from a valid envelope ``seed``, of a random kind."""
    env = msgpack.unpackb(seed, raw=False)
    kind = rng.randrange(10)
    if kind == 0:  # random bytes
        return bytes(rng.getrandbits(8) for _ in range(rng.randrange(0, 64)))
    if kind == 1:  # truncated
        return seed[:rng.randrange(0, len(seed))]
    if kind == 2:  # over-long: trailing bytes after the envelope
        return seed + bytes(rng.getrandbits(8) for _ in range(rng.randrange(1, 16)))
    fields = [k for k in env if k not in ("v", "type")]
    f = rng.choice(fields)
    if kind == 3:  # a wrong type in a field (a map fits no field; text none but strings)
        env[f] = rng.choice(["text", {"a": 1}]) if not isinstance(env[f], str) else 12345
    elif kind == 4:  # an unknown version or type name
        if rng.random() < 0.5:
            env["v"] = rng.choice([0, 2, 99, "1", None, 1.0])
        else:
            env["type"] = rng.choice(["Nope", "", "vehiclestate", 7])
    elif kind == 5:  # NaN or -inf in a number (+inf is "none" in some range fields)
        nums = [k for k in fields if isinstance(env[k], float)]
        env[rng.choice(nums) if nums else f] = rng.choice([float("nan"), float("-inf")])
    elif kind == 6:  # a missing field
        del env[f]
    elif kind == 7:  # lengths that disagree
        seqs = [k for k in fields if isinstance(env[k], list | bytes) and len(env[k]) > 1]
        if not seqs:
            return seed[:-1]
        k = rng.choice(seqs)
        env[k] = env[k][:-1]
    elif kind == 8:  # a huge array or bin header over short data
        header = rng.choice([b"\xdd\xff\xff\xff\xff", b"\xc6\x7f\xff\xff\xff",
                             b"\xdc\xff\xff", b"\xc6\xff\xff\xff\xff"])
        return seed[:8] + header + seed[8:16]
    else:  # negative where only non-negative makes sense
        ints = [k for k in fields if isinstance(env[k], int) and not isinstance(env[k], bool)]
        env[rng.choice(ints) if ints else f] = -rng.randrange(1, 2**40)
    return msgpack.packb(env, use_bin_type=True)


def rss_mb(pid: int, field: str = "VmRSS") -> float:
    """A process's resident memory (VmHWM: its peak) from /proc [MB]."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return round(int(line.split()[1]) / 1024, 1)
    except OSError:
        pass
    return float("nan")


class Wire(AutopilotThread):
    """The sim's PX4 autopilot on UDP, keeping every setpoint it receives."""

    def __init__(self, port: int) -> None:
        super().__init__("px4", port)
        self.setpoints: list[tuple[float, float, float, float, float]] = []
        orig = self.ap.model.on_setpoint

        def record(now_s, frame, mask, vx, vy, vz, yaw):
            self.setpoints.append((time.monotonic(), vx, vy, vz, yaw))
            return orig(now_s, frame, mask, vx, vy, vz, yaw)

        self.ap.model.on_setpoint = record  # type: ignore[method-assign]
        self.start()


def envelope_violations(setpoints, max_speed_m_s: float) -> int:
    bad = 0
    for _, vx, vy, vz, yaw in setpoints:
        if not all(math.isfinite(x) for x in (vx, vy, vz)) or math.hypot(vx, vy) > \
                max_speed_m_s + 1e-6 or (not math.isnan(yaw) and not math.isfinite(yaw)):
            bad += 1
    return bad


def fuzz(per_key: int) -> dict:
    endpoint = "tcp/127.0.0.1:17998"
    router = open_session(router_config([endpoint]))
    udp = 14000 + os.getpid() % 1000
    wire = Wire(udp)
    env = {**os.environ, "FOAM_ZENOH_MODE": "client", "FOAM_ZENOH_CONNECT": endpoint}
    services = {"camera": [], "lidar": [], "planner": [],
                "mavlink": ["--connection", f"udpin:127.0.0.1:{udp}"]}
    procs = {n: subprocess.Popen([str(BIN / f"foam-{n}"), "--log-level", "ERROR", *extra],
                                 env=env) for n, extra in services.items()}
    cfg = load_config(overrides=[f"zenoh.connect={endpoint}"], env={})
    bus = Bus.open(cfg, "fuzz")
    k = bus.keys
    inputs = {k.image: "Image", k.state: "VehicleState", k.scan: "LidarScan",
              k.camera_occupancy: "SectorOccupancy", k.lidar_occupancy: "SectorOccupancy",
              k.goal: "Goal", k.command: "VelocityCommand", k.decision: "PlannerDecision"}
    readers = {k.image: ["camera"], k.state: ["camera", "lidar", "planner"],
               k.scan: ["lidar", "mavlink"], k.camera_occupancy: ["planner"],
               k.lidar_occupancy: ["planner"], k.goal: ["planner"], k.command: ["mavlink"],
               k.decision: ["mavlink"]}
    out: dict = {"per_key": per_key, "keys": len(inputs)}
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            live = {s["service"] for s in query_status(bus.session, k, 1.0)}
            if set(services) <= live:
                break
        before = {s["service"]: s.get("counters", {}) for s in query_status(bus.session, k, 2.0)}
        pubs = {key: bus.session.declare_publisher(
            key, congestion_control=zenoh.CongestionControl.BLOCK) for key in inputs}
        time.sleep(1.0)
        rng = random.Random(0)
        stop = threading.Event()
        valid_sent = {"n": 0}

        def valid_traffic() -> None:  # what a flight puts on the bus meanwhile
            vpubs = {key: bus.publisher(key, lossless=True) for key in (k.state, k.scan, k.goal,
                                                                        k.lidar_occupancy)}
            vpubs[k.goal].put(m.Goal(time.time_ns(), 1, (30.0, 0.0, 2.0), 3.0, 1.0, None))
            i = 0
            while not stop.is_set():
                i += 1
                now = time.time_ns()
                odd = now if i % 50 else (0 if i % 100 else now + 10**18)  # far past / future
                vpubs[k.state].put(m.VehicleState(odd, i, (0.0, 0.0, 2.0), (1.0, 0.0, 0.0), 0.0,
                                                  0.0, 0.0, 0.0, True, "OFFBOARD"))
                valid_sent["n"] += 1
                if i % 10 == 0:
                    vpubs[k.scan].put(m.LidarScan(now, i, -math.pi, 2 * math.pi / 360, 40.0,
                                                  np.full(360, 8.0, np.float32)))
                    valid_sent["n"] += 1
                time.sleep(0.01)

        feeder = threading.Thread(target=valid_traffic, daemon=True)
        feeder.start()
        t0 = time.monotonic()
        sent_bad: dict[str, int] = dict.fromkeys(inputs, 0)
        seeds = valid_samples(time.time_ns())
        for i in range(per_key):
            if i % 1000 == 0:  # seeds with current stamps, so that only the damage is wrong
                seeds = valid_samples(time.time_ns())
            for key, typ in inputs.items():
                pubs[key].put(malformed(rng, seeds[typ]))
                sent_bad[key] += 1
        out["fuzz_s"] = round(time.monotonic() - t0, 1)
        out["malformed_sent"] = sum(sent_bad.values())
        time.sleep(3.0)  # the services drain what is queued
        stop.set()
        feeder.join(2)
        time.sleep(1.0)
        after = {s["service"]: s for s in query_status(bus.session, k, 3.0)}
        for name in services:
            c0, c1 = before.get(name, {}), after.get(name, {}).get("counters", {})
            expected = sum(sent_bad[key] for key, who in readers.items() if name in who)
            rejected = c1.get("rejected", 0) - c0.get("rejected", 0)
            out[f"{name}_alive"] = procs[name].poll() is None and name in after
            out[f"{name}_malformed_received"] = expected
            out[f"{name}_rejected"] = rejected
            out[f"{name}_valid_received"] = c1.get("received", 0) - c0.get("received", 0)
            out[f"{name}_handler_errors"] = c1.get("handler_errors", 0)
            out[f"{name}_rss_peak_mb"] = rss_mb(procs[name].pid, "VmHWM")
        out["valid_sent"] = valid_sent["n"]
        out["setpoints_on_wire"] = len(wire.setpoints)
        out["setpoints_outside_envelope"] = envelope_violations(wire.setpoints,
                                                                cfg.bridge.max_speed_m_s)
        out["crashes"] = sum(not out[f"{n}_alive"] for n in services)
        out["all_malformed_rejected"] = all(
            out[f"{n}_rejected"] == out[f"{n}_malformed_received"] for n in services)
    finally:
        bus.close()
        for p in procs.values():
            p.terminate()
        for p in procs.values():
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
        wire.close()
        router.close()
    return out


# ---------------------------------------------------------------- the flood


def flood(seconds: float, rate_hz: float) -> dict:
    secure = REPO / "deploy" / "zenoh" / "secure"
    root = Path(tempfile.mkdtemp(prefix="foam-flood-"))
    subprocess.run([sys.executable, str(REPO / "deploy/zenoh/make_certs.py"), "--out",
                    str(root)], check=True, capture_output=True)
    port = 17997
    for name in ("router.json5", "client.json5"):
        text = (secure / name).read_text().replace("/etc/foam/zenoh", str(root))
        text = text.replace("tls/0.0.0.0:7447", f"tls/127.0.0.1:{port}")
        text = text.replace("tls/localhost:7447", f"tls/localhost:{port}")
        (root / name).write_text(text)
    router = subprocess.Popen([str(BIN / "foam-router"), "--zenoh-config",
                               str(root / "router.json5")], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    time.sleep(1.5)

    def login(user: str, pw_file: Path | None = None) -> Bus:
        cfg = load_config(overrides=[f"zenoh.config_file={root / 'client.json5'}",
                                     f"zenoh.username={user}",
                                     f"zenoh.password_file={pw_file or root / 'passwords' / user}"],
                          env={})
        return Bus.open(cfg, user)

    udp = 15000 + os.getpid() % 1000
    wire = Wire(udp)
    bridge = subprocess.Popen([str(BIN / "foam-mavlink"), "--log-level", "ERROR",
                               "--zenoh-config", str(root / "client.json5"), "--set",
                               "zenoh.username=mavlink", "--set",
                               f"zenoh.password_file={root / 'passwords' / 'mavlink'}",
                               "--connection", f"udpin:127.0.0.1:{udp}"])
    out: dict = {"seconds": seconds, "rate_hz": rate_hz}
    stop = threading.Event()
    try:
        planner = login("planner")
        attacker = login("camera")
        bad = root / "wrong"
        bad.write_text("not-the-password")
        try:
            login("planner", bad).close()
            out["wrong_password_connected"] = True
        except zenoh.ZError:
            out["wrong_password_connected"] = False
        time.sleep(3.0)  # the bridge finds the autopilot and its routes form
        seq = {"n": 0}

        def plan() -> None:  # the real planner's 30 Hz stream: commands that must flow
            pub = planner.publisher(planner.keys.command)
            while not stop.is_set():
                seq["n"] += 1
                now = time.time_ns()
                pub.put(m.VelocityCommand(now, seq["n"], now, 1.0, 0.0, 0.0, 2.0, False))
                time.sleep(1 / 30)

        threading.Thread(target=plan, daemon=True).start()
        time.sleep(5.0)
        n_before = len(wire.setpoints)
        base = [t for t, *_ in wire.setpoints[-60:]]
        flood_pub = attacker.session.declare_publisher(attacker.keys.command)
        evil = encode(m.VelocityCommand(time.time_ns(), 1, time.time_ns(), 9.0, math.pi, 0.0,
                                        2.0, False))
        t0 = time.monotonic()
        n = 0
        while time.monotonic() - t0 < seconds:
            flood_pub.put(evil)
            n += 1
            lag = n / rate_hz - (time.monotonic() - t0)
            if lag > 0:
                time.sleep(lag)
        elapsed = time.monotonic() - t0
        during = wire.setpoints[n_before:]
        stop.set()
        out["flood_puts"] = n
        out["flood_rate_hz_achieved"] = round(n / elapsed)
        # the flood's commands are 9 m/s backwards: any such setpoint came from it
        out["flood_setpoints_on_wire"] = sum(1 for _, vx, vy, *_ in during
                                             if math.hypot(vx, vy) > 5.0)
        out["planner_setpoints_on_wire"] = sum(1 for _, vx, vy, *_ in during
                                               if 0.5 < math.hypot(vx, vy) <= 1.5)
        periods = np.diff([t for t, *_ in during]) * 1e3
        base_periods = np.diff(base) * 1e3
        out["setpoint_period_ms_p50"] = round(float(np.percentile(periods, 50)), 2)
        out["setpoint_period_ms_p99"] = round(float(np.percentile(periods, 99)), 2)
        out["setpoint_period_ms_p99_before"] = round(float(np.percentile(base_periods, 99)), 2)
        planner.close()
        attacker.close()
    finally:
        stop.set()
        bridge.terminate()
        bridge.wait(10)
        wire.close()
        router.terminate()
        router.wait(10)
    return out


def children(pid: int) -> dict[int, str]:
    """pid -> command name of the processes whose parent is ``pid``."""
    out = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            if int(fields[1]) == pid:
                argv = (stat.parent / "cmdline").read_bytes().split(b"\0")
                # a console script runs as "python /path/foam-camera ...": name it by the script
                name = Path(argv[0].decode()).name
                if name.startswith("python") and len(argv) > 1:
                    name = Path(argv[1].decode()).name
                out[int(stat.parent.name)] = name
        except (OSError, IndexError, ValueError):
            continue
    return out


def soak(minutes: float) -> dict:
    from foam_common.keys import SimKeys

    endpoint = "tcp/127.0.0.1:17996"
    run_dir = Path(tempfile.mkdtemp(prefix="foam-soak-"))
    up = subprocess.Popen([str(BIN / "foam"), "up", "--autopilot", "px4", "--world", "forest",
                           "--listen", endpoint, "--run-dir", str(run_dir), "--log-level",
                           "WARNING"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(4.0)
    cfg = load_config(overrides=[f"zenoh.connect={endpoint}"], env={})
    bus = Bus.open(cfg, "soak")
    results: list[dict] = []
    ages: dict[int, list[float]] = {}
    t0 = time.monotonic()
    control = bus.publisher(SimKeys.episode_control, lossless=True)

    def on_result(r: m.EpisodeResult, _t: int) -> None:
        results.append(dict(r.__dict__))
        control.put(m.EpisodeControl(time.time_ns(), len(results) + 1, "reset", "forest",
                                     len(results), 4.5, 2.0))

    courses: list[float] = []

    def on_command(c: m.VelocityCommand, arrived: int) -> None:
        minute = int((time.monotonic() - t0) // 60)
        ages.setdefault(minute, []).append((arrived - c.stamp_ns) / 1e6)
        courses.append(c.course_rad)

    bus.subscribe(SimKeys.episode_result, m.EpisodeResult, on_result)
    bus.subscribe(bus.keys.command, m.VelocityCommand, on_command)
    rss: dict[str, list[float]] = {}
    anon: dict[str, list[float]] = {}  # the process's own pages: no library code, no shm
    try:
        while time.monotonic() - t0 < minutes * 60:
            time.sleep(10.0)
            for pid, name in children(up.pid).items():
                rss.setdefault(name, []).append(rss_mb(pid))
                anon.setdefault(name, []).append(rss_mb(pid, "RssAnon"))
        status = {s["service"]: s.get("counters", {}) for s in query_status(bus.session,
                                                                             bus.keys, 3.0)}
    finally:
        bus.close()
        up.send_signal(2)
        try:
            up.wait(30)
        except subprocess.TimeoutExpired:
            up.kill()
    out: dict = {"minutes": minutes, "episodes": len(results),
                 "successes": sum(r["outcome"] == "success" for r in results),
                 "collisions": sum(r["outcome"] == "collision" for r in results),
                 "outcomes": [r["outcome"] for r in results],
                 "times_s": [round(r["time_s"], 1) for r in results]}
    keep_logs(run_dir, out, not results or out["successes"] < len(results))
    warm = 6  # samples every 10 s: after the first minute
    for name, values in sorted(rss.items()):
        if len(values) > warm:
            out[f"rss_mb_{name}_after_1min"] = values[warm - 1]
            out[f"rss_mb_{name}_end"] = values[-1]
            out[f"rss_growth_{name}"] = round(values[-1] / values[warm - 1] - 1, 3)
            a = anon[name]
            out[f"rss_anon_growth_{name}"] = round(a[-1] / a[warm - 1] - 1, 3) \
                if a[warm - 1] > 0 else float("nan")
    # a command's age on arrival here: its stamp is the state's it was decided on (the
    # bridge stamps states on arrival from the autopilot), so this is state -> command
    minutes_seen = sorted(ages)
    out["command_age_ms_max_per_minute"] = [round(max(ages[k]), 1) for k in minutes_seen]
    out["command_age_ms_p99_per_minute"] = [round(float(np.percentile(ages[k], 99)), 1)
                                            for k in minutes_seen]
    out["course_reversals_per_1000_commands"] = course_reversals_per_1000(courses)
    out["errors"] = {n: {k: c[k] for k in ("rejected", "dropped", "handler_errors") if c.get(k)}
                     for n, c in status.items()}
    # the bridge's own count of each streamed setpoint's command age (sent − stamp)
    out["wire_age_setpoints"] = {k: v for c in status.values() for k, v in sorted(c.items())
                                 if k.startswith("wire_age_")}
    return out


REVERSAL_RAD = math.radians(15.0)


def course_reversals_per_1000(courses: list[float]) -> float:
    """How often the commanded course turns by more than 15 deg and straight back by more
    than 15 deg, per thousand commands: decisions that disagree with their predecessor."""
    if len(courses) < 3:
        return 0.0
    turn = np.angle(np.exp(1j * np.diff(np.asarray(courses))))
    big = np.abs(turn) > REVERSAL_RAD
    back = big[1:] & big[:-1] & (np.sign(turn[1:]) != np.sign(turn[:-1]))
    return round(1000.0 * float(back.sum()) / len(courses), 1)


KILL_AT_S = 3.0  # sim time into the flight


def observe(bus: Bus) -> tuple[dict[str, float], list[tuple[float, str, object]]]:
    """The sim's clock and every decision and link status, timed on arrival here."""
    from foam_common.keys import SimKeys

    sim_t = {"s": 0.0}
    events: list[tuple[float, str, object]] = []  # (wall, kind, value)
    bus.subscribe(SimKeys.clock, m.SimClock, lambda c, _t: sim_t.update(s=c.stamp_ns / 1e9))
    bus.subscribe(bus.keys.decision, m.PlannerDecision,
                  lambda d, _t: events.append((time.monotonic(), "decision", d)))
    bus.subscribe(bus.keys.link, m.LinkStatus,
                  lambda s_, _t: events.append((time.monotonic(), "link", s_)))
    return sim_t, events


def first_after(events, pred, since: float, origin: float | None = None) -> float | None:
    """Seconds from ``origin`` (default ``since``) to the first event after ``since``
    that ``pred(kind, value)`` accepts."""
    for wall, kind, v in events:
        if wall >= since and pred(kind, v):
            return round(wall - (since if origin is None else origin), 2)
    return None


def flight_result(run_dir: Path, out: dict) -> np.ndarray | None:
    """The episode's outcome, time and clearance into ``out``; its trajectory (t, x, y, z,
    speed, yaw), or None when the sim wrote no result. The services' logs in ``run_dir``
    are kept (``out["logs"]``) only for a flight that did not succeed."""
    import json

    path = run_dir / "result.json"
    if not path.exists():
        out["outcome"] = "no result"
        keep_logs(run_dir, out, True)
        return None
    record = json.loads(path.read_text())
    r = record["result"]
    out["outcome"], out["min_clearance_m"] = r["outcome"], round(r["min_clearance_m"], 2)
    out["time_s"] = round(r["time_s"], 1)
    keep_logs(run_dir, out, r["outcome"] != "success")
    return np.array(record["trajectory"])


def keep_logs(run_dir: Path, out: dict, keep: bool) -> None:
    """A run's folder named in ``out`` to read, or removed (a matrix a day fills /tmp)."""
    if keep:
        out["logs"] = str(run_dir)
    else:
        shutil.rmtree(run_dir, ignore_errors=True)


def below_half_m_s_after(traj: np.ndarray, t0_s: float) -> float | None:
    """Seconds from sim time ``t0_s`` until the vehicle is below 0.5 m/s."""
    after = traj[traj[:, 0] >= t0_s]
    slow = after[after[:, 4] < 0.5]
    return round(float(slow[0, 0] - t0_s), 2) if len(slow) else None


# which sensor set the planner must fall back to when one dies, and that set's speed cap
SURVIVOR = {"camera": ("lidar-only", "lidar_only_speed_m_s"),
            "lidar": ("camera-only", "camera_only_speed_m_s")}


def failsafe_times(events, cfg, failed: str, since: float) -> dict:
    """From the fault: the first decision that no longer uses the ``failed`` sensor (and
    the speed cap it set), and the first fused one after it."""
    alone, cap_field = SURVIVOR[failed]
    out: dict = {}
    found: list = []

    def dropped(k, v) -> bool:
        if k == "decision" and v.sensors in (alone, "none"):
            found.append(v)
            return True
        return False

    out["to_failsafe_s"] = first_after(events, dropped, since)
    if found:
        out["failsafe_cap_m_s"] = round(found[0].speed_cap_m_s, 2)
        out["cap_within_limit"] = found[0].speed_cap_m_s <= getattr(cfg.planner,
                                                                      cap_field) + 1e-6
        out["fused_again_s"] = first_after(
            events, lambda k, v: k == "decision" and v.sensors == "fused",
            since + out["to_failsafe_s"], since)
    return out


def kill_one(autopilot: str, target: str, seed: int = 1) -> dict:
    """One real-time flight with the bridge and the sim autopilot; ``target`` killed with
    SIGKILL at KILL_AT_S, restarted by ``foam up --restart``; what the vehicle did."""

    endpoint = f"tcp/127.0.0.1:{17990 + seed}"
    run_dir = Path(tempfile.mkdtemp(prefix=f"foam-kill-{target}-"))
    up = subprocess.Popen([str(BIN / "foam"), "up", "--autopilot", autopilot, "--world",
                           "forest", "--seed", str(seed), "--exit-after", "--restart",
                           "--listen", endpoint, "--run-dir", str(run_dir), "--set",
                           "sim.t_max_s=45", "--log-level", "WARNING"],
                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(3.0)
    cfg = load_config(overrides=[f"zenoh.connect={endpoint}"], env={})
    bus = Bus.open(cfg, "kill")
    sim_t, events = observe(bus)
    out: dict = {"autopilot": autopilot, "killed": target}
    try:
        deadline = time.monotonic() + 60
        while sim_t["s"] < KILL_AT_S and time.monotonic() < deadline:
            time.sleep(0.02)
        victims = [pid for pid, name in children(up.pid).items() if name == f"foam-{target}"]
        kill_wall, kill_sim = time.monotonic(), sim_t["s"]
        for pid in victims:
            os.kill(pid, 9)
        out["kill_sim_s"] = round(kill_sim, 2)
        up.wait(120)
    except subprocess.TimeoutExpired:
        up.kill()
    finally:
        bus.close()
    traj = flight_result(run_dir, out)
    if traj is None:
        return out

    def since_kill(pred) -> float | None:
        return first_after(events, pred, kill_wall)

    if target in SURVIVOR:
        out.update(failsafe_times(events, cfg, target, kill_wall))
    if target == "planner":
        out["bridge_hold_s"] = since_kill(lambda k, v: k == "link" and v.link == "hold")
        out["bridge_asks_autopilot_hold_s"] = since_kill(
            lambda k, v: k == "link" and v.link == "lost")
    if target in ("planner", "mavlink"):
        out["streaming_again_s"] = since_kill(lambda k, v: k == "link" and v.link == "streaming")
        out["vehicle_below_0.5_m_s_after_s"] = below_half_m_s_after(traj, kill_sim)
    return out


def kill_matrix() -> dict:
    rows = [kill_one(ap, target) for ap in ("px4", "ardupilot")
            for target in ("camera", "lidar", "planner", "mavlink")]
    return {"runs": rows, "collisions": sum(r.get("outcome") == "collision" for r in rows)}


class LossyRelay:
    """The MAVLink link through a relay on loopback: the sim sends to ``listen_port``, the
    relay to the bridge on ``bridge_port`` and the bridge's answers back; each packet is
    dropped with probability ``loss`` or delivered ``delay_s`` late, both ways."""

    def __init__(self, listen_port: int, bridge_port: int, loss: float, delay_s: float,
                 seed: int = 0) -> None:
        import socket

        self.sim_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sim_side.bind(("127.0.0.1", listen_port))
        self.bridge_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.bridge_side.bind(("127.0.0.1", 0))
        self.bridge_addr = ("127.0.0.1", bridge_port)
        self.sim_addr: tuple[str, int] | None = None
        self.loss, self.delay_s, self.rng = loss, delay_s, random.Random(seed)
        self.counts = {"forwarded": 0, "dropped": 0}
        self.queue: list[tuple[float, int, object, bytes, tuple]] = []
        self.cond = threading.Condition()
        self.stop = threading.Event()
        self._n = 0
        for target, args in ((self._receive, (self.sim_side, True)),
                             (self._receive, (self.bridge_side, False)), (self._deliver, ())):
            threading.Thread(target=target, args=args, daemon=True).start()

    def _relay(self, sock, data: bytes, addr) -> None:
        import heapq

        with self.cond:
            if self.rng.random() < self.loss:
                self.counts["dropped"] += 1
                return
            self._n += 1
            heapq.heappush(self.queue, (time.monotonic() + self.delay_s, self._n, sock, data,
                                        addr))
            self.cond.notify()

    def _receive(self, sock, from_sim: bool) -> None:
        sock.settimeout(0.2)
        while not self.stop.is_set():
            try:
                data, addr = sock.recvfrom(65536)
            except OSError:
                continue
            if from_sim:
                self.sim_addr = addr
                self._relay(self.bridge_side, data, self.bridge_addr)
            elif self.sim_addr is not None:
                self._relay(self.sim_side, data, self.sim_addr)

    def _deliver(self) -> None:
        import heapq

        while not self.stop.is_set():
            with self.cond:
                while not self.queue or self.queue[0][0] > time.monotonic():
                    wait = self.queue[0][0] - time.monotonic() if self.queue else 0.2
                    self.cond.wait(max(wait, 0.0005))
                    if self.stop.is_set():
                        return
                _, _, sock, data, addr = heapq.heappop(self.queue)
                self.counts["forwarded"] += 1
            sock.sendto(data, addr)  # type: ignore[attr-defined]

    def close(self) -> None:
        self.stop.set()
        with self.cond:
            self.cond.notify_all()
        self.sim_side.close()
        self.bridge_side.close()


FAULT_AT_S = 3.0
FAULTS = ("camera-freeze", "lidar-zeros", "lidar-max", "mode-refused", "mavlink-loss-10",
          "mavlink-loss-30", "mavlink-delay-200", "router-kill", "clock-forward-5s",
          "clock-back-5s")
CLOCK_STEP_S = {"clock-forward-5s": 5.0, "clock-back-5s": -5.0}


def fault_one(autopilot: str, fault: str, seed: int = 1) -> dict:
    """One real-time flight with the bridge and the sim autopilot and one fault."""

    from foam_cli.launcher import SIM_MAVLINK_PORT

    port = 18100 + FAULTS.index(fault) * 2 + (autopilot == "ardupilot")
    endpoint = f"tcp/127.0.0.1:{port}"
    run_dir = Path(tempfile.mkdtemp(prefix=f"foam-fault-{fault}-"))
    sets = ["sim.t_max_s=45"]
    extra: list[str] = ["--listen", endpoint]
    relay = router = None
    if fault in ("camera-freeze", "lidar-zeros", "lidar-max"):
        sets.append(f"sim.faults={fault}@{FAULT_AT_S:g}s")
    elif fault == "mode-refused":
        sets = ["sim.t_max_s=15", "sim.faults=mode-refused@0s"]
    elif fault.startswith("mavlink-"):
        loss = float(fault.rsplit("-", 1)[1]) / 100 if "loss" in fault else 0.0
        delay = float(fault.rsplit("-", 1)[1]) / 1000 if "delay" in fault else 0.0
        relay_port = 18300 + FAULTS.index(fault) * 2 + (autopilot == "ardupilot")
        relay = LossyRelay(relay_port, SIM_MAVLINK_PORT, loss, delay, seed)
        extra += ["--mavlink-via", f"127.0.0.1:{relay_port}"]
    elif fault == "router-kill":
        def start_router() -> subprocess.Popen:
            return subprocess.Popen([str(BIN / "foam-router"), "--listen", endpoint],
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

        router = start_router()
        time.sleep(1.0)
        extra = ["--router", endpoint]
    env = dict(os.environ)
    clock_file = run_dir / "clock-offset-s"
    if fault in CLOCK_STEP_S:  # every process of the graph on one stepped host clock
        env[CLOCK_OFFSET_FILE_ENV] = str(clock_file)
    up = subprocess.Popen([str(BIN / "foam"), "up", "--autopilot", autopilot, "--world",
                           "forest", "--seed", str(seed), "--exit-after", "--run-dir",
                           str(run_dir), *extra, *(a for s_ in sets for a in ("--set", s_)),
                           "--log-level", "WARNING"],
                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    time.sleep(3.0)
    cfg = load_config(overrides=[f"zenoh.connect={endpoint}"], env={})
    bus = Bus.open(cfg, "faults")
    sim_t, events = observe(bus)
    out: dict = {"autopilot": autopilot, "fault": fault}
    fault_wall = None
    try:
        deadline = time.monotonic() + 60
        while sim_t["s"] < FAULT_AT_S and time.monotonic() < deadline and up.poll() is None:
            time.sleep(0.02)
        fault_wall, out["fault_sim_s"] = time.monotonic(), round(sim_t["s"], 2)
        if fault in CLOCK_STEP_S:
            clock_file.write_text(f"{CLOCK_STEP_S[fault]:+g}\n")
        if router is not None:
            router.kill()
            router.wait()
            time.sleep(1.0)
            restarted_wall = time.monotonic()
            router = start_router()
        up.wait(120)
    except subprocess.TimeoutExpired:
        up.kill()
    finally:
        bus.close()
        if relay is not None:
            out["relay"] = dict(relay.counts)
            relay.close()
        if router is not None:
            router.kill()
    sim_log = (run_dir / "sim.log").read_text(errors="replace") if \
        (run_dir / "sim.log").exists() else ""
    out["autopilot_failsafes"] = sum(sim_log.count(s_) for s_ in (
        "offboard lost", "guided velocity timeout"))
    out["mode_refusals"] = sim_log.count("refused")
    traj = flight_result(run_dir, out)
    if traj is None:
        return out
    out["max_speed_m_s"] = round(float(traj[:, 4].max()), 2)
    if fault_wall is None:
        return out
    if fault in ("camera-freeze", "lidar-zeros", "lidar-max"):
        out.update(failsafe_times(events, cfg,
                                  "camera" if fault == "camera-freeze" else "lidar", fault_wall))
    if fault in CLOCK_STEP_S:  # what the step did to the decisions in the next 3 s
        after = [v for wall, k, v in events
                 if k == "decision" and fault_wall <= wall < fault_wall + 3.0]
        out["decisions_3s_after"] = len(after)
        out["failsafe_decisions_3s_after"] = sum(v.mode == "failsafe" for v in after)
        out["failsafe_reasons"] = sorted({v.reason for v in after if v.mode == "failsafe"})
    if fault == "router-kill":  # the observer here is cut off too: the rest from the track
        out["streaming_after_restart_s"] = first_after(
            events, lambda k, v: k == "link" and v.link == "streaming", restarted_wall)
    out["vehicle_below_0.5_m_s_after_s"] = below_half_m_s_after(traj, out["fault_sim_s"])
    return out


def fault_matrix(only: list[str] | None = None) -> dict:
    rows = [fault_one(ap, f) for ap in ("px4", "ardupilot") for f in FAULTS
            if not only or f in only]
    return {"runs": rows, "collisions": sum(r.get("outcome") == "collision" for r in rows)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("what", choices=["fuzz", "flood", "soak", "kill", "faults"])
    p.add_argument("--minutes", type=float, default=10.0)
    p.add_argument("--per-key", type=int, default=100_000)
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--rate", type=float, default=10_000.0)
    p.add_argument("--only", nargs="+", choices=FAULTS, help="faults: these of the matrix")
    p.add_argument("--json")
    args = p.parse_args()
    run = {"fuzz": lambda: fuzz(args.per_key), "flood": lambda: flood(args.seconds, args.rate),
           "soak": lambda: soak(args.minutes), "kill": kill_matrix,
           "faults": lambda: fault_matrix(args.only)}
    out = run[args.what]()
    report(out, args.json)


if __name__ == "__main__":
    main()
