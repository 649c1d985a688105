"""foam-camera: frames in (a device, a file, or the image key), camera occupancy out."""

from __future__ import annotations

import argparse
import time
from collections import deque

import cv2
import numpy as np

from foam_common import messages as m
from foam_common.bus import Latest
from foam_common.config import parse_resolution
from foam_common.frames import STATES_HELD, StepFilter
from foam_common.runtime import now_ns
from foam_common.service import Service, service_main
from services.camera.core import CameraCore, perceive_image
from services.camera.sources import DeviceSource, FileSource, SourceError, is_device

WAIT_S = 0.1
REOPEN_BACKOFF_S = (0.5, 1.0, 2.0, 4.0, 5.0)
JPEG_QUALITY = 80


class CameraService(Service):
    """Camera perception: Shi-Tomasi + pyramidal LK, eq. 1, per sector."""

    name = "camera"

    def setup(self) -> None:
        c = self.cfg.camera
        self.core = CameraCore(c, self.cfg.sectors)
        # the newest states: the depth takes the pose at each frame's stamp
        self.states: deque[m.VehicleState] = deque(maxlen=STATES_HELD)
        steps = StepFilter()  # a step of the estimate is no motion: see foam_common.frames
        self.bus.subscribe(self.keys.state, m.VehicleState,
                           lambda s, _arrived: self.states.append(steps.filter(s)))
        self.out = self.bus.publisher(self.keys.camera_occupancy)
        self.image_out = self.bus.publisher(self.keys.image) if c.publish_image else None
        self._last_image_pub = 0.0
        self._seq = 0
        self.device: DeviceSource | None = None
        self.frames = None
        if c.source == "zenoh":
            self.images: Latest[m.Image] = self.bus.latest(self.keys.image, m.Image)
            self.mode.set("zenoh", f"subscribed to {self.keys.image}")
        elif is_device(c.source):
            w, h = parse_resolution(c.resolution)
            self.device = DeviceSource(c.source, w, h, c.fps, c.exposure)
            self._backoff = 0
            self._next_open = 0.0
            self.mode.set("device")
        else:
            try:
                self.file = FileSource(c.source, c.fps)
            except SourceError as exc:
                raise SystemExit(f"foam-camera: {exc}") from None
            self.frames = iter(self.file.frames())
            self._period = 1.0 / self.file.fps
            self.mode.set("file")

    def tick(self) -> None:
        if self.cfg.camera.source == "zenoh":
            self._tick_zenoh()
        elif self.device is not None:
            self._tick_device()
        else:
            self._tick_file()

    def _tick_zenoh(self) -> None:
        image = self.images.wait_newest(WAIT_S, self.counters)  # frames we were too busy for
        if image is not None:
            self._perceive(image)

    def _perceive(self, image: m.Image) -> None:
        try:
            occ = perceive_image(self.core, image, tuple(self.states))
        except ValueError as exc:  # an undecodable JPEG, a wrong shape
            self.counters.add("rejected")
            self.log.warning("frame %d rejected: %s", image.seq, exc)
            return
        if occ is None:  # frozen: publish nothing, the planner's camera watchdog trips
            self.counters.add("frozen")
            if self.core.frozen_frames == 1 or self.core.frozen_frames % 300 == 0:
                self.log.warning("frame %d repeats the previous one exactly (%d so far): "
                                 "camera frozen, not published", image.seq,
                                 self.core.frozen_frames)
            return
        self.out.put(occ)
        self.core.replenish()  # after the put: the occupancy does not wait for it

    def _frame(self, gray: np.ndarray, stamp_ns: int) -> None:
        self._seq += 1
        image = m.Image(stamp_ns=stamp_ns, seq=self._seq, width_px=gray.shape[1],
                        height_px=gray.shape[0], encoding="mono8",
                        data=np.ascontiguousarray(gray).tobytes(),
                        hfov_rad=self.cfg.sectors.hfov_rad)
        if self.cfg.camera.perceive:
            self._perceive(image)
        self._maybe_publish_image(image, gray)

    def _maybe_publish_image(self, image: m.Image, gray: np.ndarray) -> None:
        c = self.cfg.camera
        if self.image_out is None or time.monotonic() - self._last_image_pub < \
                1.0 / c.publish_image_hz:
            return
        self._last_image_pub = time.monotonic()
        if c.publish_jpeg:
            ok, buf = cv2.imencode(".jpg", gray, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
            if ok:
                image = m.Image(image.stamp_ns, image.seq, image.width_px, image.height_px,
                                "jpeg", buf.tobytes(), image.hfov_rad)
        self.image_out.put(image)

    def _tick_device(self) -> None:
        assert self.device is not None
        if time.monotonic() < self._next_open:
            self.shutdown.wait(WAIT_S)
            return
        try:
            gray = self.device.read()
        except SourceError as exc:
            delay = REOPEN_BACKOFF_S[min(self._backoff, len(REOPEN_BACKOFF_S) - 1)]
            self._backoff += 1
            self._next_open = time.monotonic() + delay
            self.counters.add("device_errors")
            self.mode.set("reconnecting", f"{exc}; retrying in {delay:.1f} s")
            return
        self._backoff = 0
        self.mode.set("device")
        self._frame(gray, now_ns())

    def _tick_file(self) -> None:
        t0 = time.monotonic()
        frame = next(self.frames, None)
        if frame is None:
            self.mode.set("finished", "end of the file")
            self.shutdown.set()
            return
        self._frame(frame.gray, now_ns())
        self.shutdown.wait(max(0.0, self._period - (time.monotonic() - t0)))

    def close(self) -> None:
        if self.device is not None:
            self.device.close()


def add_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--source", help="zenoh | /dev/videoN | N | video file | 'glob*.png'")
    p.add_argument("--publish-image", action="store_true",
                   help="also publish the raw image (perception off-board)")
    p.add_argument("--jpeg", action="store_true", help="publish the raw image as JPEG")
    p.add_argument("--capture-only", action="store_true",
                   help="publish the images, perceive nothing (perception on a ground station)")
    p.add_argument("--camera-mode", choices=["paper", "foam"], help="camera.mode")


FLAGS = (("source", "camera.source"), ("publish_image", "camera.publish_image"),
         ("capture_only", "camera.publish_image=true"), ("capture_only", "camera.perceive=false"),
         ("jpeg", "camera.publish_jpeg"), ("camera_mode", "camera.mode"))


def main(argv: list[str] | None = None) -> int:
    return service_main(CameraService, add_args, FLAGS, argv)


if __name__ == "__main__":
    raise SystemExit(main())
