"""Every planner flies its recorded episodes as it did when they were recorded.

``tests/golden/trajectories.json`` holds a few seconds of each planner's flight, the
hashes of every frame, scan and command (``python -m tests.golden.record`` writes it). On
the platform it was recorded on (CPU, numpy, OpenCV, pybullet) the flight must be the
same to the last bit; elsewhere a library's other SIMD path may round differently, and
the trajectory must stay within a few centimetres.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.golden.record import FILE, SPEED_M_S, fly, platform_key

pytestmark = [pytest.mark.integration, pytest.mark.slow]

RECORDED = json.loads(FILE.read_text())
ELSEWHERE_M = 0.05


@pytest.mark.parametrize("episode", RECORDED["episodes"],
                         ids=lambda e: f"{e['planner']}-{e['world']}-{e['seed']}"
                                       f"-{e.get('speed_m_s', SPEED_M_S):g}")
def test_the_recorded_flight_is_flown_again(episode):
    again = fly(episode["planner"], episode["world"], episode["seed"], episode["seconds"],
                episode.get("realism", "ideal"), episode.get("speed_m_s", SPEED_M_S))
    want, got = np.array(episode["trajectory"]), np.array(again["trajectory"])
    assert again["outcome"] == episode["outcome"]
    assert got.shape == want.shape
    if platform_key() == RECORDED["platform"]:
        np.testing.assert_array_equal(got, want)
        for k in ("frames_sha256", "scans_sha256", "commands_sha256"):
            assert again[k] == episode[k], k
    else:
        np.testing.assert_allclose(got[:, 1:4], want[:, 1:4], atol=ELSEWHERE_M)
