"""``foam replay FILE.mcap``: the recorded envelopes back on their keys, with their spacing.

    foam replay run.mcap [--rate R|0] [--keys PATTERN[,PATTERN]] [--start S] [--end E]
                         [--lockstep]

Only the raw channels (message encoding ``msgpack``: the envelopes as received) are
replayed; the Foxglove view channels of the same file are for looking at. The file is read
as a stream, so a recording whose recorder was killed replays up to its last whole chunk
and the command says how far it got. ``--lockstep`` replays for a planner under test: the
recorded planner outputs are left out, and after each vehicle state the replay waits for
the planner's decision on it before going on, so the planner sees exactly the inputs it
saw when recorded, whatever the machine's load.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass

import msgpack

from foam_common import messages as m
from foam_common.bus import (
    Bus,
    Publisher,
    add_session_args,
    config_from_args,
    exit_on_config_error,
)
from foam_common.codec import WIRE_VERSION
from foam_common.keys import Keys

log = logging.getLogger("foam.replay")
ENVELOPE_ENCODING = "msgpack"
LOCKSTEP_WAIT_S = 2.0


@dataclass
class Envelope:
    key: str
    payload: bytes
    log_time_ns: int


@dataclass
class ReadReport:
    messages: int = 0
    skipped_version: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    error: str = ""  # why the file ended early ("" for a whole file)


def read_envelopes(path: str, report: ReadReport) -> Iterator[Envelope]:
    """The envelopes of an MCAP file in file order; a truncated or corrupt file ends the
    iteration with ``report.error`` set instead of raising."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    channels: dict[int, str] = {}
    try:
        with open(path, "rb") as f:
            for record in StreamReader(f).records:
                if isinstance(record, Channel):
                    if record.message_encoding == ENVELOPE_ENCODING:
                        channels[record.id] = record.topic
                elif isinstance(record, Message) and record.channel_id in channels:
                    version = _version(record.data)
                    if version != WIRE_VERSION:
                        report.skipped_version += 1
                        continue
                    report.messages += 1
                    report.first_ns = report.first_ns or record.log_time
                    report.last_ns = record.log_time
                    yield Envelope(channels[record.channel_id], record.data, record.log_time)
    except (McapError, EOFError, ValueError, OSError) as exc:  # zstd/lz4 on a cut chunk too
        report.error = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
    except Exception as exc:  # the decompressors raise their own kinds on a cut chunk
        report.error = f"{type(exc).__name__}: {exc}"


def _version(payload: bytes) -> object:
    try:
        env = msgpack.unpackb(payload, raw=False, strict_map_key=False)
    except (ValueError, msgpack.UnpackException):
        return None
    return env.get("v") if isinstance(env, dict) else None


def matches(key: str, patterns: list[str]) -> bool:
    import zenoh

    return any(zenoh.KeyExpr(p).intersects(zenoh.KeyExpr(key)) for p in patterns)


def add_replay_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="an MCAP file written by foam-record (or foam evaluate --record)")
    p.add_argument("--rate", type=float, default=1.0,
                   help="1 = as recorded, 2 = twice as fast, 0 = as fast as possible")
    p.add_argument("--keys", default="foam/**",
                   help="key expressions to replay, comma-separated (default foam/**)")
    p.add_argument("--start", type=float, default=0.0, help="from S s into the recording")
    p.add_argument("--end", type=float, default=float("inf"), help="until E s into it")
    p.add_argument("--lockstep", action="store_true",
                   help="for a planner under test: leave out the recorded planner outputs and "
                        "wait for the planner's decision on each state")
    add_session_args(p)


def run_replay(args: argparse.Namespace) -> int:
    if args.rate < 0:
        raise SystemExit("foam replay: --rate must be >= 0 (0: as fast as possible)")
    cfg = exit_on_config_error(lambda: config_from_args(args))
    try:
        open(args.file, "rb").close()
    except OSError as exc:
        raise SystemExit(f"foam replay: {args.file}: {exc.strerror}") from None
    patterns = [p.strip() for p in args.keys.split(",") if p.strip()]
    keys = Keys(cfg.vehicle_id)
    planner_out = {keys.command, keys.decision}
    report = ReadReport()
    decided = threading.Condition()
    last_decision = [-1]
    with Bus.open(cfg, "replay") as bus:
        if args.lockstep:
            def on_decision(d: m.PlannerDecision, _t: int) -> None:
                with decided:
                    last_decision[0] = max(last_decision[0], d.stamp_ns)
                    decided.notify_all()

            bus.subscribe(keys.decision, m.PlannerDecision, on_decision)
        pubs: dict[str, Publisher] = {}
        time.sleep(0.5)  # let the routes to the subscribers form (as foam goto does)
        t0_wall: float | None = None
        sent = waited = 0
        for env in read_envelopes(args.file, report):
            rel_s = (env.log_time_ns - (report.first_ns or env.log_time_ns)) / 1e9
            if rel_s < args.start or not matches(env.key, patterns):
                continue
            if rel_s > args.end:
                break
            if args.lockstep and env.key in planner_out:
                continue
            if args.rate > 0:
                t0_wall = t0_wall if t0_wall is not None else time.monotonic() - \
                    (rel_s - args.start) / args.rate
                delay = t0_wall + (rel_s - args.start) / args.rate - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            pub = pubs.get(env.key)
            if pub is None:
                pub = pubs[env.key] = bus.publisher(env.key, lossless=True)
                time.sleep(0.05)  # a new publisher's route
            pub.put_raw(env.payload)
            sent += 1
            if args.lockstep and env.key == keys.state:
                stamp = msgpack.unpackb(env.payload)["stamp_ns"]
                with decided:
                    if not decided.wait_for(lambda s=stamp: last_decision[0] >= s,
                                            LOCKSTEP_WAIT_S):
                        waited += 1
        time.sleep(0.3)  # the last puts on their way
    span = ((report.last_ns or 0) - (report.first_ns or 0)) / 1e9
    print(f"foam replay: {sent} messages from {args.file} ({report.messages} envelopes, "
          f"{span:.1f} s recorded)" + (f"; {report.skipped_version} of an unknown envelope "
                                       f"version skipped" if report.skipped_version else "")
          + (f"; {waited} states without a decision within {LOCKSTEP_WAIT_S} s"
             if waited else ""))
    if report.error:
        print(f"foam replay: {args.file} is truncated or corrupt ({report.error}); readable "
              f"up to {span:.1f} s, {report.messages} envelopes: replayed that part")
        return 2 if report.messages == 0 else 0
    return 0
