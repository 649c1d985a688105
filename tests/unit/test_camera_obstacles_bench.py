"""benchmarks/camera_obstacles.py: what a phantom's pixel shows, on a drawn scene."""

from __future__ import annotations

import math
import sys
from types import SimpleNamespace

import numpy as np
import pytest

W, H, F = 320, 240, 160.0  # a 90 deg camera
EYE = np.array([0.0, 0.0, 2.0])
ROT = np.eye(3)  # looking along +x, left +y, up +z
WALL_M = 20.0


def scene_depth() -> np.ndarray:
    """Along the optical axis: the ground below the horizon, a wall 20 m ahead above."""
    below = (np.arange(H) - (H - 1) / 2) / F
    with np.errstate(divide="ignore"):
        ground = np.where(below > 0, EYE[2] / below, np.inf)
    return np.repeat(np.minimum(ground, WALL_M)[:, None], W, axis=1).astype(np.float32)


def feature_at(u: float, v: float, ranged_m: float, rel: float = 0.1):
    """One obstacle feature at pixel (u, v), ranged ``ranged_m`` along the axis; and the
    point the planner was given for it."""
    ray = ROT[:, 0] - ROT[:, 1] * (u - (W - 1) / 2) / F - ROT[:, 2] * (v - (H - 1) / 2) / F
    point = EYE + ranged_m * ray
    fd = SimpleNamespace(obstacle=np.array([True]), point_enu_m=point[None],
                         rel_error=np.array([rel]), pixel_px=np.array([[u, v]]))
    return fd, EYE[:2] + (point[:2] - EYE[:2]) * (1 - rel)


@pytest.mark.parametrize("v, ranged_m, shows", [
    ((H - 1) / 2 + 40, 4.0, "ground"),  # the ground 8 m out behind a point ranged at 4
    ((H - 1) / 2 - 20, 5.0, "beyond"),  # the wall at 20 m behind one ranged at 5
    ((H - 1) / 2 - 20, 15.0, "at_its_range"),  # ... and behind one ranged at 15
])
def test_a_phantoms_pixel_is_told_by_what_the_scene_shows_there(v, ranged_m, shows):
    sys.path.insert(0, "benchmarks")
    from camera_obstacles import what_the_pixel_shows

    fd, given = feature_at((W - 1) / 2 + 10, v, ranged_m)
    truth = {"depth_m": scene_depth(), "eye": EYE, "rot": ROT}
    camera = SimpleNamespace(hfov=math.pi / 2)
    assert what_the_pixel_shows(given, fd, truth, camera) == shows
    # a remembered point far from every feature is not matched to one
    assert what_the_pixel_shows(given + 1.0, fd, truth, camera) == "unmatched"
