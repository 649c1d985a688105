"""foam-lidar: scans in (the scan key), lidar occupancy out."""

from __future__ import annotations

import argparse

from foam_common import messages as m
from foam_common.bus import Latest
from foam_common.service import Service, service_main
from services.lidar.core import LidarCore, perceive_scan

WAIT_S = 0.1


class LidarService(Service):
    """Lidar perception: FOV crop, d_max, eq. 2, free corridors."""

    name = "lidar"
    sections = ("lidar",)

    def setup(self) -> None:
        src = self.cfg.lidar.source
        if src != "zenoh":
            raise SystemExit(f"foam-lidar: lidar.source = {src!r}: this build reads scans from "
                             f"Zenoh only ('zenoh'); hardware drivers publish on "
                             f"{self.keys.scan}")
        self.core = LidarCore(self.cfg.lidar)
        self.state: Latest[m.VehicleState] = self.bus.latest(self.keys.state, m.VehicleState)
        self.scans: Latest[m.LidarScan] = self.bus.latest(self.keys.scan, m.LidarScan)
        self.out = self.bus.publisher(self.keys.lidar_occupancy)
        self.mode.set("zenoh", f"subscribed to {self.keys.scan}")

    def tick(self) -> None:
        scan = self.scans.wait_newest(WAIT_S, self.counters)
        if scan is not None:
            self.out.put(perceive_scan(self.core, scan, self.state.get()))


def add_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--source", help="zenoh (default)")


def overrides(args: argparse.Namespace) -> list[str]:
    return [f"lidar.source={args.source}"] if args.source else []


def main(argv: list[str] | None = None) -> int:
    return service_main(LidarService, add_args, overrides, argv)


if __name__ == "__main__":
    raise SystemExit(main())
