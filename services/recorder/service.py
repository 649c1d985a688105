"""foam-record: every envelope on the bus to an MCAP file and/or a live Foxglove view.

Off by default on the vehicle. The Zenoh callback only queues ``(key, payload, arrival)``;
the main loop writes, so a slow disk or viewer never slows the flight path: when the
queue is full the newest sample is dropped and counted (``dropped`` in ``foam status``).
An MCAP file is written in chunks of ``record.chunk_kb``: a killed recorder leaves every
chunk but the last readable (``foam replay`` reads what is there and says how far).
"""

from __future__ import annotations

import argparse
import os
import queue
import time

import foxglove

from foam_common.service import Service, service_main
from services.recorder.view import FoxgloveView, open_mcap

DRAIN_S = 0.05  # the main loop writes for this long, then turns (status, watchdog)


def recording_path(template: str, now: float | None = None) -> str:
    return template.replace("{time}", time.strftime("%Y%m%d-%H%M%S", time.localtime(now)))


class RecorderService(Service):
    """Recorder and live view."""

    name = "record"

    @classmethod
    def preflight(cls, cfg) -> None:
        c = cfg.record
        if not c.file and not c.view:
            raise SystemExit("foam-record: nothing to do: give --out FILE.mcap (record.file) "
                             "and/or --view (record.view)")
        if c.file:
            folder = os.path.dirname(os.path.abspath(recording_path(c.file)))
            try:
                os.makedirs(folder, exist_ok=True)
            except OSError as exc:
                raise SystemExit(f"record.file = {c.file!r}: cannot make the folder {folder}: "
                                 f"{exc.strerror}") from None

    def setup(self) -> None:
        c = self.cfg.record
        self.ctx = foxglove.Context()
        self.path = recording_path(c.file) if c.file else ""
        self.writer = open_mcap(self.path, self.ctx, c.chunk_kb) if self.path else None
        self.server = foxglove.start_server(name=f"foam {self.cfg.vehicle_id}", host=c.host,
                                            port=c.port, context=self.ctx) if c.view else None
        self.view = FoxgloveView(self.ctx, self.cfg.vehicle_id,
                                 self.cfg.sectors.hfov_rad, c.jpeg_quality)
        self.queue: queue.Queue[tuple[str, bytes, int]] = queue.Queue(maxsize=c.queue)
        self.bus.subscribe_raw(c.keys, self._on_sample)
        self._t0 = time.monotonic()
        self.mode.set("recording" if self.path else "viewing",
                      " and ".join(x for x in (self.path, self.server and
                                               f"ws://{c.host}:{self.server.port}") if x))

    def _on_sample(self, key: str, payload: bytes, arrived_ns: int) -> None:
        try:
            self.queue.put_nowait((key, payload, arrived_ns))
            self.counters.add("received")
        except queue.Full:
            self.counters.add("dropped")

    def tick(self) -> None:
        end = time.monotonic() + DRAIN_S
        while time.monotonic() < end:
            try:
                key, payload, t = self.queue.get(timeout=DRAIN_S)
            except queue.Empty:
                return
            self.view.envelope(key, payload, t)

    def status(self) -> dict:
        out = super().status()
        v = self.view.counters
        seconds = max(time.monotonic() - self._t0, 1e-6)
        out["recording"] = {"file": self.path, "messages": v.written, "unknown": v.unknown,
                            "bytes_in": v.bytes_written,
                            "file_bytes": os.path.getsize(self.path) if self.path and
                            os.path.exists(self.path) else 0,
                            "rate_hz": round(v.written / seconds, 1),
                            "queued": self.queue.qsize(),
                            "view": f"ws://{self.cfg.record.host}:{self.server.port}"
                            if self.server else ""}
        return out

    def close(self) -> None:
        while True:  # what is queued still goes in
            try:
                self.view.envelope(*self.queue.get_nowait())
            except queue.Empty:
                break
        if self.writer is not None:
            self.writer.close()
            self.log.info("recorded %d messages to %s (%d bytes)", self.view.counters.written,
                          self.path, os.path.getsize(self.path))
        if self.server is not None:
            self.server.stop()


def add_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", metavar="FILE.mcap", help="record to this file ({time}: the start)")
    p.add_argument("--view", action="store_true", help="serve the live Foxglove view")
    p.add_argument("--port", type=int, help="the view's port (default 8765)")


FLAGS = (("out", "record.file"), ("view", "record.view"), ("port", "record.port"))


def main(argv: list[str] | None = None) -> int:
    return service_main(RecorderService, add_args, FLAGS, argv)


if __name__ == "__main__":
    raise SystemExit(main())
