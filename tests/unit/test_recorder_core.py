"""The recorder's pictures: frames, colours and sector geometry, without the SDK."""

from __future__ import annotations

import math

import numpy as np
import pytest

from foam_common.frames import FLU_FROM_CAMERA, enu_from_flu, quaternion_xyzw
from services.recorder import core


def matrix(q):
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


@pytest.mark.parametrize("rpy", [(0.0, 0.0, 0.0), (0.1, -0.2, 2.5), (-0.4, 0.3, -1.0)])
def test_the_viewed_attitude_is_the_states(rpy):
    np.testing.assert_allclose(matrix(quaternion_xyzw(*rpy)), enu_from_flu(*rpy),
                               atol=1e-12)


def test_the_camera_optical_frame_looks_along_the_nose():
    np.testing.assert_allclose(matrix(core.CAMERA_OPTICAL_QUATERNION), FLU_FROM_CAMERA,
                               atol=1e-12)


def test_sector_wedges_run_left_to_right_and_the_occupied_one_is_short_and_red():
    fused = (0.0, 0.0, 0.9, 0.1, 0.0)
    wedges = core.sector_wedges(fused, (False,) * 5, math.radians(90))
    assert len(wedges) == 5
    first, _ = wedges[0]
    assert (first[:, 1] >= -1e-9).all()  # sector 0 is on the left (+y in base_link)
    assert (wedges[-1][0][:, 1] <= 1e-9).all()
    reach = [np.linalg.norm(p[:, :2], axis=1).max() for p, _ in wedges]
    assert reach[2] < reach[0] and reach[0] == pytest.approx(core.WEDGE_RANGE_M)
    (r2, g2, _, _), (r0, g0, _, _) = wedges[2][1], wedges[0][1]
    assert r2 > g2 and g0 > r0
    assert core.occupancy_rgba(0.1, blocked=True)[0] > 0.8


def test_image_overlay_columns_span_the_image_and_scans_skip_no_returns():
    cols = core.sector_boundary_columns(9, 320, math.radians(90))
    assert cols[0] == pytest.approx(-0.5, abs=0.6) and cols[-1] == pytest.approx(319.5, abs=0.6)
    assert (np.diff(cols) > 0).all()
    start, end, ranges = core.scan_for_view(-math.pi, 0.5, np.array([1.0, np.inf, np.nan, 0.0]))
    assert (start, end) == (-math.pi, -math.pi + 1.5) and ranges == [1.0, 0.0, 0.0, 0.0]


def test_the_path_keeps_moves_only():
    path = core.TrackLine(max_points=3, min_step_m=0.5)
    assert path.add((0, 0, 2)) and not path.add((0.1, 0, 2)) and path.add((1, 0, 2))
    path.add((2, 0, 2))
    path.add((3, 0, 2))
    assert path.points[0] == (1.0, 0.0, 2.0) and len(path.points) == 3  # bounded
