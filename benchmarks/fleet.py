"""What a fleet costs, per vehicle, with perception on the ground station.

    python benchmarks/fleet.py [--vehicles 1,2,4] [--seed 0] [--json PATH]

For each fleet size it flies ``foam up --world crossing --vehicles N --perception ground
--ground-services camera,lidar`` in lockstep (a router per vehicle joined to the ground
station's, every vehicle's camera and lidar perception and the sim on the ground, each
planner on its vehicle's router) and measures, per vehicle:

- the bus load: messages and bytes per flight second on the vehicle's keys (``foam/<vid>/``,
  counted by a subscriber on the ground router), and of those the ones that cross the
  vehicle's link (what the planner hears and says: occupancies, state, goal, lockstep
  ticks and the other vehicles' states in, commands and decisions out);
- the ground station's CPU: the CPU seconds of the ground's camera and lidar processes per
  flight second and vehicle (in lockstep the flight runs at whatever pace the machine
  allows, so this is the share of a core one vehicle needs in real time);
- the sim's image-to-command latency per vehicle (p50 / p99): in lockstep the sim serves
  the vehicles in turn, so it includes the turns of the vehicles before.

Growth is linear when the per-vehicle figures stay flat with N.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.report import report
from foam_common.bus import free_endpoint, open_session
from foam_common.config import ZenohConfig
from foam_common.keys import vehicle_ids

CLOCK_TICKS_S = 100  # /proc/<pid>/stat's utime and stime unit (USER_HZ)
# what crosses a vehicle's link: the planner's inputs from the ground and its outputs
LINK_KEYS = ("perception/", "/state", "mission/goal", "sim/lockstep/tick", "planner/")


def cpu_s(pid: int) -> float | None:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS_S


def fly(n: int, seed: int) -> dict:
    ground = free_endpoint()
    run = Path(tempfile.mkdtemp(prefix=f"foam-fleet-{n}-"))
    argv = [str(Path(sys.executable).parent / "foam"), "up", "--world", "crossing", "--seed",
            str(seed), "--vehicles", str(n), "--perception", "ground", "--ground-services",
            "camera,lidar", "--listen", ground, "--exit-after", "--run-dir", str(run),
            "--log-level", "INFO"]
    launcher = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                text=True)
    out: list[str] = []
    threading.Thread(target=lambda: out.extend(launcher.stdout), daemon=True).start()
    counts: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    lock = threading.Lock()

    def on_sample(sample) -> None:
        key = str(sample.key_expr)
        with lock:
            c = counts[key]
            c[0] += 1
            c[1] += len(sample.payload.to_bytes())

    time.sleep(1.0)
    tap = open_session(ZenohConfig(mode="client", connect=(ground,)))
    sub = tap.declare_subscriber("foam/**", on_sample)
    cpu: dict[int, float] = {}
    cpu_at_start: dict[int, float] = {}  # when the flight began: start-up is not flying
    pids: dict[str, int] = {}
    sim_log = run / "sim.log"
    while launcher.poll() is None:
        for line in list(out):
            m = re.search(r"started (\S+) \(pid (\d+)\)", line)
            if m:
                pids[m.group(1)] = int(m.group(2))
        flying = sim_log.exists() and "-> flying" in sim_log.read_text()
        for pid in pids.values():
            v = cpu_s(pid)
            if v is not None:
                cpu[pid] = v
                if not flying:
                    cpu_at_start[pid] = v
        time.sleep(0.2)
    sub.undeclare()
    tap.close()
    record = json.loads((run / "result.json").read_text())
    rows = record.get("vehicles") or [{"vehicle_id": vehicle_ids(1)[0],
                                       "result": record["result"]}]
    flight_s = max(float(r["result"]["time_s"]) for r in rows)
    ground_cpu = sum(cpu.get(pid, 0.0) - cpu_at_start.get(pid, 0.0)
                     for name, pid in pids.items() if name.split("-")[0] in ("camera", "lidar"))
    per_vehicle = []
    for row in rows:
        vid = row["vehicle_id"]
        mine = {k: c for k, c in counts.items() if k.startswith(f"foam/{vid}/")}
        link = {k: c for k, c in mine.items() if any(s in k for s in LINK_KEYS)}
        # the others' states cross this vehicle's link too (the planner's traffic)
        traffic = [c for k, c in counts.items() if k.endswith("/state")
                   and not k.startswith(f"foam/{vid}/")]
        r = row["result"]
        own_s = float(r["time_s"])  # its keys carry messages while it flies
        per_vehicle.append({
            "vehicle_id": vid, "outcome": r["outcome"],
            "bus_msgs_per_s": round(sum(c[0] for c in mine.values()) / own_s, 1),
            "bus_kB_per_s": round(sum(c[1] for c in mine.values()) / own_s / 1e3, 1),
            "link_msgs_per_s": round((sum(c[0] for c in link.values())
                                      + sum(c[0] for c in traffic)) / own_s, 1),
            "link_kB_per_s": round((sum(c[1] for c in link.values())
                                    + sum(c[1] for c in traffic)) / own_s / 1e3, 1),
            "latency_ms_p50": round(float(r["command_latency_ms_p50"]), 1),
            "latency_ms_p99": round(float(r["command_latency_ms_p99"]), 1)})
    return {"vehicles": n, "flight_s": round(flight_s, 1),
            "outcome": record["result"]["outcome"],
            "ground_cpu_s_per_flight_s": round(ground_cpu / flight_s, 3),
            "ground_cpu_per_vehicle": round(ground_cpu / flight_s / n, 3),
            "per_vehicle": per_vehicle}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--vehicles", default="1,2,4", help="fleet sizes, comma-separated")
    p.add_argument("--seed", type=int, default=0, help="crossing world seed")
    p.add_argument("--json")
    args = p.parse_args()
    sizes = [int(v) for v in args.vehicles.split(",")]
    runs = [fly(n, args.seed) for n in sizes]
    report({"benchmark": "fleet", "seed": args.seed, "runs": runs}, args.json)


if __name__ == "__main__":
    main()
