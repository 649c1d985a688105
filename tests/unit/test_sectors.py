"""Sector geometry: left to right, the median straight ahead."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from foam_common.sectors import (
    bearing_of_column,
    centre_bearings_rad,
    column_of_bearing,
    corridor_free_distance,
    corridor_rays,
    edge_bearings_rad,
    median_index,
    sector_of_bearing,
    sector_of_column,
)

FOV = math.radians(90)


def test_nine_sectors_of_ten_degrees_left_to_right():
    c = np.degrees(centre_bearings_rad(9, FOV))
    assert np.allclose(c, [40, 30, 20, 10, 0, -10, -20, -30, -40])
    assert median_index(9) == 4


@pytest.mark.parametrize("bearing_deg, sector", [
    (44.9, 0), (35.1, 0), (34.9, 1), (0.0, 4), (-4.9, 4), (-5.1, 5), (-45.0, 8), (45.0, 0),
    (45.1, -1), (-45.1, -1), (180.0, -1),
])
def test_bearing_to_sector(bearing_deg, sector):
    assert int(sector_of_bearing(np.radians(bearing_deg), 9, FOV)) == sector


def test_camera_sector_edges_are_the_lidar_sector_edges():
    # GIVEN a 640 px image over 90 deg: the sector edges in columns are where the
    # pinhole model puts the bearings +-5, +-15, +-25, +-35 deg (not equal columns)
    edges_u = column_of_bearing(edge_bearings_rad(9, FOV), 640, FOV)
    assert edges_u[0] == pytest.approx(-0.5) and edges_u[-1] == pytest.approx(639.5)
    widths = -np.diff(edges_u[::-1])
    assert widths[4] == pytest.approx(2 * 320 * math.tan(math.radians(5)), rel=1e-9)
    assert widths[0] > 1.7 * widths[4]  # the edge sectors are wider in pixels (1/cos^2)
    # the column just inside each edge belongs to the sector on that side
    for i, u in enumerate(edges_u[1:-1]):
        assert sector_of_column(np.array([u - 0.01, u + 0.01]), 640, 9, FOV).tolist() == \
            [i, i + 1]


@given(st.floats(-44.99, 44.99), st.sampled_from([(640, 9), (320, 9), (1280, 15), (641, 5)]))
def test_a_bearing_falls_in_the_same_sector_for_camera_and_lidar(bearing_deg, geometry):
    width, m = geometry
    b = math.radians(bearing_deg)
    # exactly on an edge, a float round trip may cross it: that is no disagreement
    assume(np.abs(edge_bearings_rad(m, FOV) - b).min() > 1e-9)
    u = column_of_bearing(b, width, FOV)
    assert bearing_of_column(u, width, FOV) == pytest.approx(b, abs=1e-9)
    assert int(sector_of_column(u, width, m, FOV)) == int(sector_of_bearing(b, m, FOV))


def test_columns_left_to_right_are_sectors_left_to_right():
    assert sector_of_column(np.array([-0.5, 0.0, 319.5, 639.0, 639.5]), 640, 9,
                            FOV).tolist() == [0, 0, 4, 8, 8]


def _corridor_every_point(dirs: np.ndarray, px: np.ndarray, py: np.ndarray,
                          hw: float) -> np.ndarray:
    """The corridor distances with every point tried against every ray."""
    along = dirs[:, :1] * px + dirs[:, 1:] * py
    lateral = np.abs(dirs[:, :1] * py - dirs[:, 1:] * px)
    hits = (lateral < hw) & (along > 0)
    contact = np.where(hits, along - np.sqrt(np.maximum(hw * hw - lateral**2, 0.0)), np.inf)
    per_ray = contact.min(axis=1)
    return np.maximum(np.minimum(np.minimum(per_ray[0:-1:2], per_ray[1::2]), per_ray[2::2]), 0)


@pytest.mark.parametrize("m, fov_deg, hw", [(9, 90, 0.7), (1, 10, 0.3), (63, 170, 1.5),
                                             (5, 120, 0.05)])
def test_corridor_distances_are_those_of_every_point_tried(m: int, fov_deg: float,
                                                            hw: float) -> None:
    # the points left out before the work are ones no corridor meets: the points
    # crowd the fan's edges, inside and out, near and far
    rng = np.random.default_rng(m)
    h = math.radians(fov_deg) / 2
    edge = rng.choice([-h, h], 4000) + rng.normal(0, 0.3, 4000)
    r = np.concatenate([rng.uniform(0.01, 3 * hw, 2000), rng.uniform(0.01, 30, 2000)])
    px, py = r * np.cos(edge), r * np.sin(edge)
    dirs = corridor_rays(m, math.radians(fov_deg))
    for lo in range(0, 4000, 40):  # a few points at a time: each one can decide a ray
        got = corridor_free_distance(dirs, px[lo:lo + 40], py[lo:lo + 40], hw)
        assert np.array_equal(got, _corridor_every_point(dirs, px[lo:lo + 40],
                                                         py[lo:lo + 40], hw))
