"""A camera image between two processes on one host: Zenoh's network path against its
shared memory.

    python benchmarks/zenoh_shm.py [--json PATH] [--n 300]

An embedded router runs in this process; a second process subscribes to the image key and
answers each image with its 8-byte sequence number on another key. Each round trip
(image put -> the answer back here) is timed for a 640x480 mono8 payload (307 kB) put as
bytes and put from a shared-memory buffer (``zenoh.shm.ShmProvider``, both sessions with
``transport/shared_memory`` enabled), interleaved, with the subscriber reading the payload
either way; ``shm_delivered_as_shm`` is the share of the shared-memory puts that reached the
subscriber still in shared memory (through the router). ``shm_rtt_ratio`` is shared
memory over bytes (< 1: shared memory is faster).
"""

from __future__ import annotations

import argparse
import json
import struct
import subprocess
import sys
import threading
import time

import numpy as np
import zenoh
from report import percentile, report

W, H = 640, 480
PAYLOAD = W * H


def config(mode: str, endpoint: str) -> zenoh.Config:
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("listen/endpoints" if mode == "router" else "connect/endpoints",
                   json.dumps([endpoint]))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("transport/shared_memory/enabled", "true")
    return c


def echo(endpoint: str) -> None:
    """The subscriber: read each image, answer with its sequence number."""
    s = zenoh.open(config("client", endpoint))
    ack = s.declare_publisher("bench/shm/ack")

    def on(sample: zenoh.Sample) -> None:
        data = sample.payload.to_bytes()  # the subscriber reads the image either way
        # the answer says whether the image came as shared memory
        ack.put(data[:8] + (b"s" if sample.payload.as_shm() is not None else b"b"))

    s.declare_subscriber("bench/shm/img", on)
    print("ready", flush=True)
    sys.stdin.read()  # until the parent closes it
    s.close()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json")
    p.add_argument("--n", type=int, default=300)
    p.add_argument("--endpoint", default="tcp/127.0.0.1:17998")
    p.add_argument("--echo", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.echo:
        echo(args.endpoint)
        return
    router = zenoh.open(config("router", args.endpoint))
    child = subprocess.Popen([sys.executable, __file__, "--echo", "--endpoint", args.endpoint],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout is not None and child.stdout.readline().strip() == "ready"
        s = zenoh.open(config("client", args.endpoint))
        got: dict[int, float] = {}
        ev = threading.Event()

        came_as_shm: list[bool] = []

        def on_ack(sample: zenoh.Sample) -> None:
            raw = sample.payload.to_bytes()
            seq = struct.unpack("<Q", raw[:8])[0]
            got[seq] = time.perf_counter()
            if seq % 2:
                came_as_shm.append(raw[8:9] == b"s")
            ev.set()

        s.declare_subscriber("bench/shm/ack", on_ack)
        pub = s.declare_publisher("bench/shm/img")
        provider = zenoh.shm.ShmProvider.default_backend(PAYLOAD * 8)
        image = bytearray(np.random.default_rng(0).integers(0, 255, PAYLOAD, np.uint8))
        time.sleep(1.0)
        rtt: dict[str, list[float]] = {"bytes": [], "shm": []}
        for i in range(1, 2 * args.n + 1):
            kind = "shm" if i % 2 else "bytes"
            image[:8] = struct.pack("<Q", i)
            ev.clear()
            t0 = time.perf_counter()
            if kind == "shm":
                buf = provider.alloc(PAYLOAD, policy=zenoh.shm.BlockOn(
                    zenoh.shm.GarbageCollect()))
                buf[0:PAYLOAD] = image  # the frame copied in once, as a driver would
                pub.put(buf)
            else:
                pub.put(bytes(image))
            if ev.wait(1.0) and i in got:
                rtt[kind].append((got[i] - t0) * 1e3)
        s.close()
    finally:
        if child.stdin:
            child.stdin.close()
        child.wait(10)
        router.close()
    out = {"bytes_rtt_ms_p50": percentile(rtt["bytes"], 50),
           "bytes_rtt_ms_p99": percentile(rtt["bytes"], 99),
           "shm_rtt_ms_p50": percentile(rtt["shm"], 50),
           "shm_rtt_ms_p99": percentile(rtt["shm"], 99),
           "samples": min(len(rtt["bytes"]), len(rtt["shm"])), "payload_bytes": PAYLOAD,
           "shm_delivered_as_shm": round(sum(came_as_shm) / max(1, len(came_as_shm)), 3)}
    out["shm_rtt_ratio"] = round(out["shm_rtt_ms_p50"] / out["bytes_rtt_ms_p50"], 3)
    report(out, args.json)


if __name__ == "__main__":
    main()
