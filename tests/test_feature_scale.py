"""Feature scale: what a frozen encoder's features look like to SAC (tarp_core.analysis.feature_scale)."""

import numpy as np
import pytest

from tarp_core.analysis.feature_scale import feature_scale


def test_features_that_vary_along_one_direction_around_a_large_offset_read_as_one_direction_and_a_small_share():
    rng = np.random.default_rng(0)
    direction = rng.normal(size=16)
    features = 5.0 + rng.normal(size=(500, 1)) * 0.1 * direction  # one constant vector, nudged along one axis
    stats = feature_scale(features)
    assert stats["rms"] == pytest.approx(5.0, rel=0.02)
    assert stats["directions"] == pytest.approx(1.0, abs=1e-6)
    assert stats["std_over_rms"] < 0.05


def test_isotropic_features_span_every_direction_and_vary_in_full():
    features = np.random.default_rng(1).normal(size=(20_000, 8))
    stats = feature_scale(features)
    assert 7.9 < stats["directions"] <= 8.0
    assert stats["std_over_rms"] == pytest.approx(1.0, abs=0.02)


def test_too_few_frames_are_refused():
    with pytest.raises(ValueError, match="N >= 2"):
        feature_scale(np.zeros((1, 4)))
