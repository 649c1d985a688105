"""Where camera frames come from: a V4L2/UVC device, a GStreamer pipeline, a video file,
or an image glob.

Every source yields grayscale (H, W) uint8 frames. A device is opened through
OpenCV's V4L2 backend with the requested resolution and rate; files keep their own
timing (``fps`` overrides it); an image glob is read in natural order of the names,
so ``frame2`` comes before ``frame10``.
"""

from __future__ import annotations

import glob
import logging
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

log = logging.getLogger(__name__)

ROTATIONS = {0: None, 90: cv2.ROTATE_90_COUNTERCLOCKWISE, 180: cv2.ROTATE_180,
             270: cv2.ROTATE_90_CLOCKWISE}


class SourceError(RuntimeError):
    """A source that cannot be opened or has stopped delivering frames."""


def natural_key(text: str) -> list:
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", text)]


def to_gray(frame: np.ndarray, rotate_deg: int = 0) -> np.ndarray:
    if frame.ndim == 3:
        frame = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    code = ROTATIONS[rotate_deg]
    return frame if code is None else cv2.rotate(frame, code)


@dataclass
class Frame:
    index: int
    stamp_ns: int
    gray: np.ndarray


class FileSource:
    """A video file or a glob of images, as timed frames."""

    def __init__(self, spec: str, fps: float | None = None, rotate_deg: int = 0) -> None:
        if rotate_deg not in ROTATIONS:
            raise SourceError(f"rotate = {rotate_deg}: must be one of 0, 90, 180, 270")
        self.rotate = rotate_deg
        paths = sorted(glob.glob(spec), key=natural_key) if any(c in spec for c in "*?[") else []
        self.images: list[str] | None = None
        if paths:
            self.images = paths
            self.fps = fps or 30.0
        elif Path(spec).is_file():
            self.cap = cv2.VideoCapture(spec)
            if not self.cap.isOpened():
                raise SourceError(f"source {spec}: OpenCV cannot read this video")
            self.fps = fps or (self.cap.get(cv2.CAP_PROP_FPS) or 30.0)
        else:
            raise SourceError(f"source {spec!r}: no such file and no image matches the glob")
        self.spec = spec

    def frames(self) -> Iterator[Frame]:
        period_ns = int(1e9 / self.fps)
        if self.images is not None:
            for i, path in enumerate(self.images):
                img = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
                if img is None:
                    log.warning("skipping %s: not an image OpenCV can read", path)
                    continue
                yield Frame(i, i * period_ns, to_gray(img, self.rotate))
            return
        i = 0
        while True:
            ok, img = self.cap.read()
            if not ok:
                break
            yield Frame(i, i * period_ns, to_gray(img, self.rotate))
            i += 1
        self.cap.release()


GST_PREFIX = "gst:"
V4L2_MANUAL_EXPOSURE = 1  # V4L2_EXPOSURE_MANUAL; 3 is aperture priority (auto)


def has_gstreamer() -> bool:
    return any(line.strip().startswith("GStreamer:") and "YES" in line
               for line in cv2.getBuildInformation().splitlines())


class DeviceSource:
    """A V4L2/UVC camera (``/dev/video0`` or an index), or a GStreamer pipeline
    (``gst:...`` ending in ``appsink``; needs an OpenCV built with GStreamer, as JetPack's)."""

    def __init__(self, spec: str, width: int, height: int, fps: float,
                 exposure: float = -1.0) -> None:
        self.spec, self.width, self.height, self.fps = spec, width, height, fps
        self.exposure = exposure
        self.cap: cv2.VideoCapture | None = None

    def open(self) -> None:
        if self.spec.startswith(GST_PREFIX):
            if not has_gstreamer():
                raise SourceError("camera: a gst: pipeline needs OpenCV with GStreamer (the "
                                  "opencv-python-headless wheel has none; see docs/deploy.md)")
            cap = cv2.VideoCapture(self.spec[len(GST_PREFIX):], cv2.CAP_GSTREAMER)
            if not cap.isOpened():
                raise SourceError(f"camera: cannot start the pipeline {self.spec[4:]!r}")
            self.cap = cap  # the pipeline fixes size and rate itself
            log.info("camera pipeline open: %s", self.spec[len(GST_PREFIX):])
            return
        target: int | str = int(self.spec) if self.spec.isdigit() else self.spec
        cap = cv2.VideoCapture(target, cv2.CAP_V4L2)
        if not cap.isOpened():
            raise SourceError(f"camera {self.spec}: cannot open (is it plugged in? permissions?)")
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.width)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.height)
        cap.set(cv2.CAP_PROP_FPS, self.fps)
        cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)  # the newest frame, not a queue of old ones
        if self.exposure >= 0:  # a fixed exposure: auto exposure pumps the flow at edges
            ok = cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, V4L2_MANUAL_EXPOSURE) and \
                cap.set(cv2.CAP_PROP_EXPOSURE, self.exposure)
            if not ok:
                log.warning("camera %s: the device refused exposure %g; keeping its own",
                            self.spec, self.exposure)
        self.cap = cap
        log.info("camera %s open at %dx%d %.0f fps", self.spec,
                 int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)),
                 cap.get(cv2.CAP_PROP_FPS))

    def read(self) -> np.ndarray:
        if self.cap is None:
            self.open()
        ok, img = self.cap.read()  # type: ignore[union-attr]
        if not ok:
            self.close()
            raise SourceError(f"camera {self.spec}: read failed (unplugged?)")
        return to_gray(img)

    def close(self) -> None:
        if self.cap is not None:
            self.cap.release()
            self.cap = None


def is_device(spec: str) -> bool:
    return spec.isdigit() or spec.startswith(("/dev/video", GST_PREFIX))
