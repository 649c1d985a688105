"""Small tools on the bus: ``foam router``, ``goto``, ``status``, ``echo``."""

from __future__ import annotations

import argparse
import json
import math
import time
from typing import Any

import numpy as np

from foam_common import messages
from foam_common.bus import (
    DEFAULT_ENDPOINT,
    Bus,
    add_session_args,
    config_from_args,
    exit_on_config_error,
    live_services,
    open_session,
    query_status,
    router_config,
)
from foam_common.codec import DecodeError, decode
from foam_common.manifests import MANIFESTS
from foam_common.runtime import Shutdown, now_ns
from foam_common.service import WATCHDOG_PERIOD_S, SystemdNotifier

# ---------------------------------------------------------------- router


def add_router_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help=f"endpoint to listen on, repeatable (default {DEFAULT_ENDPOINT}); "
                        f"tcp/0.0.0.0:7447 lets a ground station in")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="another router to join, repeatable: a vehicle's router joins the "
                        "ground station's (a mesh)")
    p.add_argument("--zenoh-config", metavar="FILE", help="a zenoh JSON5 config (e.g. TLS)")
    p.add_argument("--log-level", default="INFO")


def run_router(args: argparse.Namespace) -> int:
    # a config file brings its own listen endpoints unless --listen overrides them
    zc = router_config(args.listen or ([] if args.zenoh_config else [DEFAULT_ENDPOINT]),
                       getattr(args, "connect", None) or ())
    if args.zenoh_config:
        from dataclasses import replace

        zc = replace(zc, config_file=args.zenoh_config)
    shutdown = Shutdown()
    notifier = SystemdNotifier()
    try:
        session = open_session(zc)
    except Exception as exc:  # zenoh.ZError: a port taken, a bad config file, no shm
        where = ", ".join(zc.listen) or args.zenoh_config
        raise SystemExit(f"foam router: cannot start a router on {where}: "
                         f"{str(exc).split(' at /')[0]}") from None
    print(f"foam router: listening on {', '.join(zc.listen) or args.zenoh_config} "
          f"(Ctrl-C to stop)", flush=True)
    notifier.ready()
    try:
        while not shutdown.requested:
            notifier.alive()
            shutdown.wait(WATCHDOG_PERIOD_S / 2)
    finally:
        notifier.notify("STOPPING=1")
        session.close()
    return 0


def router_main(argv: list[str] | None = None) -> int:
    """``foam-router``: the same as ``foam router``, named like the services for systemd."""
    from foam_common.runtime import setup_logging

    p = argparse.ArgumentParser(prog="foam-router", description="the FOAM Zenoh router")
    add_router_args(p)
    args = p.parse_args(argv)
    setup_logging(args.log_level)
    return run_router(args)


# ---------------------------------------------------------------- goto


def add_goto_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("x", type=float, help="goal east [m]")
    p.add_argument("y", type=float, help="goal north [m]")
    p.add_argument("--speed", type=float, help="[m/s] (default planner.speed_m_s)")
    p.add_argument("--altitude", type=float, help="[m] (default planner.altitude_m)")
    p.add_argument("--acceptance", type=float, default=1.0, help="arrival radius [m]")
    add_session_args(p)


def run_goto(args: argparse.Namespace) -> int:
    cfg = exit_on_config_error(lambda: config_from_args(args))
    speed = cfg.planner.speed_m_s if args.speed is None else args.speed
    altitude = cfg.planner.altitude_m if args.altitude is None else args.altitude
    for name, v in (("x", args.x), ("y", args.y), ("speed", speed), ("altitude", altitude),
                    ("acceptance", args.acceptance)):
        if not math.isfinite(v):
            raise SystemExit(f"foam goto: {name} = {v} is not a finite number")
    try:
        goal = messages.Goal(stamp_ns=now_ns(), seq=1, position_enu_m=(args.x, args.y, altitude),
                             speed_m_s=speed, acceptance_radius_m=args.acceptance,
                             start_enu_m=None)
        from foam_common.codec import encode

        encode(goal)  # the codec's ranges: a speed of 60 m/s is refused here, not dropped there
    except (ValueError, TypeError) as exc:
        raise SystemExit(f"foam goto: {exc}") from None
    with Bus.open_or_exit(cfg, "foam goto", "cli") as bus:
        pub = bus.publisher(bus.keys.goal)
        time.sleep(0.5)  # let the route to the planner's subscriber form
        pub.put(goal)
        time.sleep(0.2)
    print(f"goal ({args.x}, {args.y}) at {altitude} m, {speed} m/s -> {bus.keys.goal}")
    return 0


# ---------------------------------------------------------------- status


def add_status_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="one JSON object per service")
    p.add_argument("--timeout", type=non_negative(float), default=2.0, help="[s]")
    p.add_argument("--require", action="append", default=[], metavar="SERVICE",
                   help="exit 1 unless this service is live (repeatable; a healthcheck)")
    add_session_args(p)


def run_status(args: argparse.Namespace) -> int:
    cfg = exit_on_config_error(lambda: config_from_args(args))
    with Bus.open_or_exit(cfg, "foam status", "cli") as bus:
        time.sleep(0.3)
        live = live_services(bus.session, bus.keys, args.timeout)
        status = {s["service"]: s for s in query_status(bus.session, bus.keys, args.timeout)}
    missing = [name for name in args.require if name not in live]
    if missing:
        print(f"not live: {', '.join(missing)} (live: {', '.join(live) or 'none'})")
        return 1
    # each service's declared keys against its manifest (foam_common/manifests.py)
    differs = {name: MANIFESTS[name].differences(bus.keys, status[name])
               if name in MANIFESTS and name in status else ["no manifest" if name in status
                                                               else "no status reply"]
               for name in live}
    if args.json:
        for name in live:
            print(json.dumps({**status.get(name, {"service": name}),
                              "manifest": differs[name] or "ok"}))
        return 0
    if not live:
        print(f"no live services for vehicle {cfg.vehicle_id}")
        return 1
    print(f"{'service':<10} {'mode':<14} {'in':>8} {'out':>8} {'dropped':>8} {'rejected':>8} "
          f"manifest")
    for name in live:
        s = status.get(name, {})
        c = s.get("counters", {})
        print(f"{name:<10} {s.get('mode', '?')!s:<14} {c.get('received', '-'):>8} "
              f"{c.get('published', '-'):>8} {c.get('dropped', '-'):>8} "
              f"{c.get('rejected', '-'):>8} {'; '.join(differs[name]) or 'ok'}")
    return 0


# ---------------------------------------------------------------- echo


def add_echo_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("key_expr", help="a key expression, e.g. foam/uav1/planner/** ")
    p.add_argument("--count", type=non_negative(int), default=0,
                   help="stop after N messages (0: never)")
    p.add_argument("--json", action="store_true", help="JSON lines")
    p.add_argument("--timeout", type=non_negative(float), default=0.0,
                   help="stop after this long [s] (0: never)")
    add_session_args(p)


def non_negative(kind: type) -> Any:
    """An argparse type: a number of ``kind`` that is finite and not negative."""
    def parse(text: str) -> Any:
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a {kind.__name__}") from None
        if not (v >= 0 and math.isfinite(v)):
            raise argparse.ArgumentTypeError(f"{text!r}: must be 0 or more")
        return v

    parse.__name__ = kind.__name__
    return parse


def _plain(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return [None if not math.isfinite(x) else float(x) for x in v.tolist()]
    if isinstance(v, bytes):
        return f"<{len(v)} bytes>"
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    if isinstance(v, tuple | list):
        return [_plain(x) for x in v]
    return v


def run_echo(args: argparse.Namespace) -> int:
    import dataclasses
    import queue

    cfg = exit_on_config_error(lambda: config_from_args(args))
    shutdown = Shutdown()
    q: queue.Queue = queue.Queue()
    with Bus.open_or_exit(cfg, "foam echo", "cli") as bus:
        sub = bus.session.declare_subscriber(
            args.key_expr, lambda s: q.put((str(s.key_expr), s.payload.to_bytes())))
        n, end = 0, time.monotonic() + args.timeout if args.timeout else math.inf
        while not shutdown.requested and time.monotonic() < end:
            try:
                key, payload = q.get(timeout=0.1)
            except queue.Empty:
                continue
            try:
                msg = decode(payload)
                body = {k: _plain(v) for k, v in dataclasses.asdict(msg).items()}
                record = {"key": key, "type": type(msg).__name__, **body}
            except DecodeError as exc:
                record = {"key": key, "error": str(exc), "bytes": len(payload)}
            if args.json:
                print(json.dumps(record), flush=True)
            else:
                print(f"--- {key}\n" + "\n".join(f"{k}: {v}" for k, v in record.items()
                                                  if k != "key"), flush=True)
            n += 1
            if args.count and n >= args.count:
                break
        sub.undeclare()
    return 0 if n or not args.count else 1


