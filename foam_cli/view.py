"""``foam view``: the live Foxglove WebSocket view of whatever flies on the bus.

The recorder service without a file (``foam-record --view``), in the foreground: open
Foxglove or Lichtblick on ws://127.0.0.1:8765 with the layout deploy/foxglove/foam.json.
"""

from __future__ import annotations

import argparse

from foam_common.bus import add_session_args


def add_view_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--port", type=int, default=8765, help="the WebSocket port")
    p.add_argument("--host", default="127.0.0.1", help="0.0.0.0 lets another machine in")
    p.add_argument("--out", metavar="FILE.mcap", help="also record to this file")
    add_session_args(p)


def run_view(args: argparse.Namespace) -> int:
    from services.recorder.service import main

    argv = ["--view", "--port", str(args.port), "--set", f"record.host={args.host}",
            "--log-level", args.log_level]
    for flag in ("mode", "zenoh_config", "config", "vehicle_id"):
        value = getattr(args, flag)
        if value:
            argv += [f"--{flag.replace('_', '-')}", value]
    for endpoint in args.connect or ():
        argv += ["--connect", endpoint]
    for override in args.set:
        argv += ["--set", override]
    if args.out:
        argv += ["--out", args.out]
    return main(argv)
