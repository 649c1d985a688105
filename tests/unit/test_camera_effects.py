"""The webcam effects' shortcuts give what the plain arithmetic gives."""

from __future__ import annotations

import numpy as np
import pytest

from sim.camera_effects import BLUR_SAMPLES_MAX, _samples_exact, blur_samples


def fields(seed: int):
    rng = np.random.default_rng(seed)
    for _ in range(300):
        h, w = (int(rng.integers(3, 60)), int(rng.integers(3, 80)))
        scale = 10 ** rng.uniform(1, 3.2)
        du = (rng.normal(size=(h, w)) * scale).astype(np.float32)
        dv = (rng.normal(size=(h, w)) * scale).astype(np.float32)
        yield du, dv, float(rng.choice([0.005, 0.01, 0.013, 0.02]))


@pytest.mark.parametrize("seed", range(3))
def test_blur_samples_are_the_percentiles(seed):
    seen = set()
    for du, dv, exposure in fields(seed):
        n = blur_samples(du, dv, exposure)
        assert n == _samples_exact(du, dv, exposure)
        seen.add(n)
    assert seen == set(range(2, BLUR_SAMPLES_MAX + 1))  # every count was exercised


@pytest.mark.parametrize("k", range(1, BLUR_SAMPLES_MAX + 2))
def test_blur_samples_on_a_step_exactly(k):
    """Every pixel exactly on a step's speed: the counts cannot tell, the percentile does."""
    du = np.full((24, 32), np.float32(k / 0.01))
    dv = np.zeros_like(du)
    assert blur_samples(du, dv, 0.01) == _samples_exact(du, dv, 0.01)
    du[:12] = 0.0  # and half still: the percentile is the moving half's
    assert blur_samples(du, dv, 0.01) == _samples_exact(du, dv, 0.01)
