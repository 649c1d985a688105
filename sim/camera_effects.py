"""What a USB webcam on a moving vehicle does to its frames (the realism profile).

- **Motion blur and rolling shutter.** From the rendered frame's depth and the camera's
  own velocity and angular velocity, each pixel's image motion (the motion field of a
  pinhole camera, :func:`motion_field_px_s`). Row ``v`` is read out
  ``(v / (H - 1) - 1/2) * readout`` after the frame's stamp (the middle row's instant)
  and integrates light over the exposure around that: the frame is the average of a few
  copies of the render, each warped back along the motion field by its own time offset.
- **Auto exposure.** The light changes along the course (sun and shade in patches about
  10 m across, :class:`LightField`); the exposure follows it with a lag, so frames run
  too bright or too dark until it has caught up, and clip.
- **Delivery.** Frames arrive ``camera_delay_s`` after their capture, some not at all
  (:class:`Delivery`); the stamp stays the capture's, as a V4L2 driver gives it.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import cv2
import numpy as np

from foam_common.config import RealismConfig
from foam_common.sectors import focal_px
from sim.vehicle import Quadcopter

BLUR_SAMPLES_MAX = 6  # warped copies averaged over the exposure, at most
LIGHT_PATCH_M = 20.0  # a sun-and-shade period: patches ~10 m across
LIGHT_AHEAD_M = 6.0  # the exposure meters what lies this far ahead


def camera_axes(r_body: np.ndarray) -> np.ndarray:
    """The camera's axes (x right, y down, z forward) in the world, as columns."""
    return np.stack([-r_body[:, 1], -r_body[:, 2], r_body[:, 0]], axis=1)


def motion_field_px_s(depth_m: np.ndarray, focal: float, v_cam: np.ndarray,
                      w_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Image motion (du/dt, dv/dt) in px/s of the static scene at each pixel, for a
    camera moving at ``v_cam`` and turning at ``w_cam`` (both in camera axes), its scene
    ``depth_m`` along the optical axis: a point P = Z (x, y, 1) moves as dP = -v - w x P."""
    h, w = depth_m.shape
    x = ((np.arange(w, dtype=np.float32) - (w - 1) / 2) / focal)[None, :]
    y = ((np.arange(h, dtype=np.float32) - (h - 1) / 2) / focal)[:, None]
    z = np.maximum(depth_m, 1e-3)
    wx, wy, wz = (np.float32(c) for c in w_cam)
    # -w x P with P = Z (x, y, 1), divided by Z
    rx, ry, rz = -(wy - wz * y), -(wz * x - wx), -(wx * y - wy * x)
    tx, ty, tz = (np.float32(c) for c in v_cam)
    dx, dy, dz = -tx / z + rx, -ty / z + ry, -tz / z + rz  # dP / Z
    return focal * (dx - x * dz), focal * (dy - y * dz)


def blur_samples(du: np.ndarray, dv: np.ndarray, exposure_s: float) -> int:
    """Copies to average over the exposure: one per pixel the fastest image motion (its
    99th percentile, so a few wild pixels do not set it) moves, 2 to
    ``BLUR_SAMPLES_MAX``."""
    n = _samples_bracketed(du * du + dv * dv, exposure_s)
    return _samples_exact(du, dv, exposure_s) if n is None else n


def _samples_exact(du: np.ndarray, dv: np.ndarray, exposure_s: float) -> int:
    longest_px = float(np.percentile(np.hypot(du, dv), 99)) * exposure_s
    return int(min(BLUR_SAMPLES_MAX, max(2, math.ceil(longest_px))))


BRACKET_REL = 1e-6  # squared speeds this near a threshold leave it to the exact count


def _samples_bracketed(speed_sq: np.ndarray, exposure_s: float) -> int | None:
    """:func:`_samples_exact`'s answer from counts of the pixels above each step's speed
    (the percentile lies between two neighbouring order statistics, so counts above a
    threshold place it) without the percentile's sort and a root per pixel; None where
    a count cannot tell, rounding included."""
    n = speed_sq.size
    i = math.floor(0.99 * (n - 1))
    lo, hi = max(i - 1, 0), min(i + 2, n - 1)  # the percentile's order statistics within
    samples = 2
    for k in range(2, BLUR_SAMPLES_MAX):  # ceil(longest) > k: one more copy
        c_sq = (k / exposure_s) ** 2
        above_surely = int(np.count_nonzero(speed_sq > c_sq * (1 + BRACKET_REL)))
        above_maybe = int(np.count_nonzero(speed_sq > c_sq * (1 - BRACKET_REL)))
        if above_surely >= n - lo:  # even the lower statistic is above: faster than k
            samples = k + 1
        elif above_maybe <= n - 1 - hi:  # even the upper one is below: done
            return samples
        else:
            return None
    return samples


class LightField:
    """Sun and shade: the light at a point of the ground, 1 +- ``contrast``."""

    def __init__(self, rng: np.random.Generator, contrast: float) -> None:
        self.contrast = contrast
        a = rng.uniform(0, math.pi, 2)
        k = 2 * math.pi / LIGHT_PATCH_M
        self.k = k * np.stack([np.cos(a), np.sin(a)], axis=1)  # two wave vectors (2, 2)
        self.phase = rng.uniform(0, 2 * math.pi, 2)

    def at(self, xy: np.ndarray) -> float:
        s = float(np.mean(np.sin(self.k @ xy + self.phase)))
        return 1.0 + self.contrast * s


class WebcamEffects:
    """Blur, rolling shutter and auto exposure, applied to each rendered frame."""

    def __init__(self, cfg: RealismConfig, profile: str, width: int, hfov_rad: float,
                 frame_dt_s: float, rng: np.random.Generator) -> None:
        self.exposure_s = cfg.camera_exposure_s if cfg.on("camera_blur", profile) else 0.0
        self.readout_s = cfg.camera_readout_s \
            if cfg.on("camera_rolling_shutter", profile) else 0.0
        self.light = LightField(rng, cfg.camera_light_contrast) \
            if cfg.on("camera_auto_exposure", profile) else None
        self.tau_s, self.frame_dt_s = cfg.camera_exposure_tau_s, frame_dt_s
        self.focal = focal_px(width, hfov_rad)
        self._log_exposure: float | None = None  # log of the light the exposure is set for
        self._grid: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def active(self) -> bool:
        return bool(self.exposure_s or self.readout_s or self.light is not None)

    def apply(self, gray: np.ndarray, depth_m: np.ndarray, quad: Quadcopter,
              eye: np.ndarray) -> np.ndarray:
        if self.exposure_s or self.readout_s:
            gray = self._smear(gray, depth_m, quad, eye)
        if self.light is not None:
            gray = self._expose(gray, eye, quad.R[:, 0])
        return gray

    def _smear(self, gray: np.ndarray, depth_m: np.ndarray, quad: Quadcopter,
               eye: np.ndarray) -> np.ndarray:
        h, w = gray.shape
        axes = camera_axes(quad.R)
        v_world = quad.vel + np.cross(quad.omega_world, eye - quad.pos)
        du, dv = motion_field_px_s(depth_m, self.focal, axes.T @ v_world,
                                   axes.T @ quad.omega_world)
        if self._grid is None or self._grid[0].shape != gray.shape:
            self._grid = np.meshgrid(np.arange(w, dtype=np.float32),
                                     np.arange(h, dtype=np.float32))
        gx, gy = self._grid
        row_s = ((np.arange(h, dtype=np.float32) / max(h - 1, 1)) - 0.5)[:, None] * \
            np.float32(self.readout_s)
        n = 1 if not self.exposure_s else blur_samples(du, dv, self.exposure_s)
        offsets = [0.0] if n == 1 else np.linspace(-0.5, 0.5, n) * self.exposure_s
        acc = np.zeros(gray.shape, np.float32)
        src = gray.astype(np.float32)
        for e in offsets:
            t = row_s + np.float32(e)  # when each row saw the scene, from the render
            acc += cv2.remap(src, gx - du * t, gy - dv * t, cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_REPLICATE)
        return np.clip(acc / len(offsets) + 0.5, 0, 255).astype(np.uint8)

    def _expose(self, gray: np.ndarray, eye: np.ndarray, forward: np.ndarray) -> np.ndarray:
        light = self.light.at(eye[:2] + LIGHT_AHEAD_M * forward[:2])  # type: ignore[union-attr]
        log_light = math.log(light)
        if self._log_exposure is None:
            self._log_exposure = log_light  # set before the flight
        else:
            self._log_exposure += (log_light - self._log_exposure) * \
                (1.0 - math.exp(-self.frame_dt_s / self.tau_s))
        gain = math.exp(log_light - self._log_exposure)
        return np.clip(gray.astype(np.float32) * gain + 0.5, 0, 255).astype(np.uint8)


class Delivery:
    """Frames handed over ``delay_s`` after capture; a share ``drop`` never."""

    def __init__(self, delay_s: float, drop: float, rng: np.random.Generator) -> None:
        self.delay_ns, self.drop, self.rng = int(delay_s * 1e9), drop, rng
        self._queue: deque[tuple[int, Any]] = deque()
        self.dropped = 0
        self.overtaken = 0  # delivered late enough that a newer frame was due too

    def capture(self, now_ns: int, frame: Any) -> None:
        if self.rng.random() < self.drop:
            self.dropped += 1
            return
        self._queue.append((now_ns + self.delay_ns, frame))

    def due(self, now_ns: int) -> Any | None:
        """The newest frame due by ``now_ns`` (older ones due with it are passed over,
        as a driver that hands out its newest buffer does)."""
        out = None
        while self._queue and self._queue[0][0] <= now_ns:
            if out is not None:
                self.overtaken += 1
            out = self._queue.popleft()[1]
        return out
