"""The ViZDoom reward (paper appendix A) against hand-computed values; needs no game."""

import pytest

from tarp_core.envs.doom_reward import (PRETRAIN_TASKS, TARGET_TASKS, TASK_WEIGHTS, Measurements, doom_reward,
                                        task_weights)
from tarp_core.errors import BadInput


def test_tasks_are_the_papers_weightings():
    assert [TASK_WEIGHTS[t] for t in PRETRAIN_TASKS] == [(0, 0, 1), (0, 1, 0), (1, 1, -1)]
    assert [TASK_WEIGHTS[t] for t in TARGET_TASKS] == [(0.5, 0.5, 1)]


@pytest.mark.parametrize("task, before, after, expected", [
    ("frags", (50, 100, 0), (48, 100, 1), 1.0),                 # one kill; ammo spent does not count
    ("frags", (50, 100, 3), (50, 60, 3), 0.0),                  # damage does not count
    ("health", (50, 100, 0), (50, 70, 0), -1.0),                # -30 health / 30
    ("health", (50, 40, 0), (50, 65, 1), 25 / 30),              # a medikit (+25)
    ("ammo_health_no_frags", (10, 40, 2), (25, 70, 3), 2.0),    # 15/7.5 + 30/30 - 1
    ("ammo_health_no_frags", (20, 100, 0), (20, 100, 2), -2.0),  # two kills cost
    ("balanced", (20, 100, 0), (12.5, 85, 2), 1.25),            # 0.5*(-1) + 0.5*(-0.5) + 2
])
def test_reward_matches_hand_computed_values(task, before, after, expected):
    assert doom_reward(task_weights(task), Measurements(*before), Measurements(*after)) == pytest.approx(expected)


def test_no_change_is_no_reward():
    m = Measurements(33.0, 71.0, 4.0)
    assert all(doom_reward(w, m, m) == 0.0 for w in TASK_WEIGHTS.values())


def test_unknown_task_is_refused_with_the_accepted_ones():
    with pytest.raises(BadInput, match="unknown doom task 'battle'; accepted: frags, health, ammo_health_no_frags"):
        task_weights("battle")
