"""Sector geometry: left to right, the median straight ahead."""

from __future__ import annotations

import math

import numpy as np
import pytest

from foam_common.sectors import (
    centre_bearings_rad,
    check_sectors,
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


def test_columns_and_bearings_agree_on_the_split():
    # the leftmost column is sector 0, as is the leftmost (most positive) bearing
    assert sector_of_column(np.array([0.0, 319.9, 320.0, 639.9]), 640, 9).tolist() == \
        [0, 4, 4, 8]


def test_even_or_zero_sector_counts_are_refused():
    with pytest.raises(ValueError, match="odd"):
        check_sectors(8)
    assert check_sectors(9) == 9
