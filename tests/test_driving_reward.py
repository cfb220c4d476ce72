"""The paper's CARLA reward (appendix A) against values worked out by hand from its formula."""

import math

import pytest

from tarp_core.envs.driving_reward import (angle_term, carla_reward, centring_term, collision_intensity,
                                           reward_terms, speed_term)

DEG = math.pi / 180


@pytest.mark.parametrize("v, expected", [
    (0.0, 0.0),
    (7.5, 0.5),        # below v_min: v / 15
    (-3.0, -0.2),      # reversing is punished by the same piece
    (15.0, 1.0),       # v_min belongs to the flat piece (1, not the paper's overlapping 1 + 1)
    (22.0, 1.0),
    (30.0, 1.0),       # v_max too
    (31.0, -0.2),      # above v_max: 1 - (31 - 25) / (30 - 25)
    (35.0, -1.0),      # 1 - 10 / 5
])
def test_speed_term(v, expected):
    assert speed_term(v) == pytest.approx(expected)


@pytest.mark.parametrize("d, expected", [(0.0, 1.0), (1.5, 0.5), (-1.5, 0.5), (2.25, 0.25), (3.0, 0.0), (4.5, 0.0)])
def test_centring_term_is_zero_beyond_d_max(d, expected):
    assert centring_term(d) == pytest.approx(expected)


@pytest.mark.parametrize("r_deg, expected", [(0, 1.0), (10, 0.5), (-10, 0.5), (15, 0.25), (20, 0.0), (45, 0.0),
                                             (-90, 0.0)])
def test_angle_term_is_zero_beyond_r_max(r_deg, expected):
    assert angle_term(r_deg * DEG) == pytest.approx(expected)


def test_collision_intensity_is_mass_times_relative_speed():
    assert collision_intensity(10.0) == pytest.approx(15000.0)  # 1500 kg at 10 m/s
    assert collision_intensity(-4.0) == pytest.approx(6000.0)
    assert collision_intensity(10.0, mass=1000.0) == pytest.approx(10000.0)


def test_reward_sums_the_terms_minus_the_weighted_collision():
    # 7.5 m/s -> 0.5; 1.5 m off centre -> 0.5; 10 degrees off the lane -> 0.5
    assert carla_reward(7.5, 1.5, 10 * DEG) == pytest.approx(1.5)
    # perfect driving: 3; a 10 m/s crash costs 1e-4 * 15000 = 1.5
    assert carla_reward(20.0, 0.0, 0.0) == pytest.approx(3.0)
    assert carla_reward(20.0, 0.0, 0.0, collision_intensity(10.0)) == pytest.approx(1.5)
    # far too fast, off the lane's centre by more than d_max, crosswise: only the negative speed term
    assert carla_reward(35.0, 3.5, 90 * DEG) == pytest.approx(-1.0)
    terms = reward_terms(12.0, -0.75, -5 * DEG, 2000.0)
    assert terms == pytest.approx({"speed": 0.8, "centring": 0.75, "angle": 0.75, "collision": -0.2})
    assert carla_reward(12.0, -0.75, -5 * DEG, 2000.0) == pytest.approx(2.1)
