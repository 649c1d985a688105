"""What every service shell does the same way.

Parse the shared flags, load and log the config, open the session, hold the liveliness
token and answer status queries, stop cleanly on SIGTERM/SIGINT, and tell systemd
(``Type=notify``) when it is ready and that it is alive. A subclass only declares its
keys, stores what arrives, and does its work in :meth:`Service.tick`.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import socket
import time
from collections.abc import Callable, Sequence
from typing import Any

from foam_common.bus import (
    Bus,
    add_session_args,
    config_from_args,
    exit_on_config_error,
)
from foam_common.config import Flags, FoamConfig, flag_overrides, log_effective
from foam_common.manifests import MANIFESTS
from foam_common.runtime import Counters, HeapTrim, Shutdown, Transitions, setup_logging

WATCHDOG_PERIOD_S = 1.0


class SystemdNotifier:
    """The sd_notify datagram protocol, spoken only when systemd set NOTIFY_SOCKET."""

    def __init__(self) -> None:
        addr = os.environ.get("NOTIFY_SOCKET")
        self._sock: socket.socket | None = None
        if addr:
            self._addr = "\0" + addr[1:] if addr.startswith("@") else addr
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._last = 0.0

    def notify(self, state: str) -> None:
        if self._sock is not None:
            with contextlib.suppress(OSError):
                self._sock.sendto(state.encode(), self._addr)

    def ready(self) -> None:
        self.notify("READY=1")

    def alive(self) -> None:
        now = time.monotonic()
        if now - self._last >= WATCHDOG_PERIOD_S:
            self._last = now
            self.notify("WATCHDOG=1")


class Service:
    """A long-running shell around one core; ``name`` is its manifest's."""

    name = "service"
    sections: Sequence[str] = ()  # from the manifest

    def __init_subclass__(cls, **kw: Any) -> None:
        super().__init_subclass__(**kw)
        if cls.name in MANIFESTS:
            cls.sections = MANIFESTS[cls.name].sections

    def __init__(self, cfg: FoamConfig, args: argparse.Namespace | None = None) -> None:
        self.cfg, self.args = cfg, args
        self.log = logging.getLogger(f"foam.{self.name}")
        self.counters = Counters()
        self.shutdown = Shutdown()
        self.mode = Transitions(self.log, "starting")
        log_effective(cfg, self.name, self.sections)
        self.bus = Bus.open_or_exit(cfg, f"foam-{self.name}", self.name, self.counters)
        self.keys = self.bus.keys
        self.notifier = SystemdNotifier()

    def status(self) -> dict[str, Any]:
        return {"mode": self.mode.mode,
                "config": {s: getattr(self.cfg, s).__dict__ for s in self.sections}}

    @classmethod
    def preflight(cls, cfg: FoamConfig) -> None:
        """Check what needs no bus (files, devices named in the config) before opening it;
        raise SystemExit with a clear message."""

    def setup(self) -> None:
        """Declare publishers and subscribers."""

    def tick(self) -> None:
        """One turn of the main loop; must return within about 0.1 s."""
        raise NotImplementedError

    def close(self) -> None:
        """Release devices before the session closes."""

    def run(self) -> int:
        try:
            self.setup()
            self.bus.announce(self.status)
            self.notifier.ready()
            self.log.info("%s running (vehicle %s)", self.name, self.cfg.vehicle_id)
            heap = HeapTrim()
            while not self.shutdown.requested:
                self.tick()
                self.notifier.alive()
                heap.maybe()
        finally:
            self.notifier.notify("STOPPING=1")
            self.close()
            self.bus.close()
            self.log.info("%s stopped: %s", self.name, self.counters.snapshot())
        return 0


def service_main(cls: type[Service], add_args: Callable[[argparse.ArgumentParser], None]
                 | None = None, flags: Flags = (), argv: Sequence[str] | None = None) -> int:
    """``flags``: the service's own flags as config targets (:func:`flag_overrides`)."""
    parser = argparse.ArgumentParser(prog=f"foam-{cls.name}", description=cls.__doc__)
    if add_args:
        add_args(parser)
    add_session_args(parser)
    parser.add_argument("--check-config", action="store_true",
                        help="validate the flags and configuration, print what this service "
                             "would run with (JSON), and exit")
    args = parser.parse_args(argv)
    setup_logging(args.log_level)
    cfg = exit_on_config_error(
        lambda: config_from_args(args, flag_overrides(args, flags)))
    cls.preflight(cfg)
    if args.check_config:
        sections = ("zenoh", *cls.sections)
        print(json.dumps({"service": cls.name, "vehicle_id": cfg.vehicle_id,
                          **{s: getattr(cfg, s).__dict__ for s in sections}}))
        return 0
    return cls(cfg, args).run()
