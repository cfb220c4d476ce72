"""The ViZDoom reward of the paper (appendix A): weighted changes of ammunition, health and frags.

    r_t = c_ammo * (ammo_t - ammo_{t-1}) / 7.5
        + c_health * (health_t - health_{t-1}) / 30
        + c_frags * (frags_t - frags_{t-1}) / 1

Each task is one weighting (c_ammo, c_health, c_frags); the normalisers (7.5, 30, 1)
are the paper's. Kept apart from the env so that the reward can be checked against
hand-computed values without the game installed.
"""

from typing import Dict, NamedTuple, Tuple

NORMALISERS = (7.5, 30.0, 1.0)  # ammunition, health, frags (appendix A)

# Task name -> (c_ammo, c_health, c_frags): the paper's three pretraining weightings and its target.
TASK_WEIGHTS: Dict[str, Tuple[float, float, float]] = {
    "frags": (0.0, 0.0, 1.0),                    # hunt: only kills count
    "health": (0.0, 1.0, 0.0),                   # stay healthy: collect medikits, avoid damage
    "ammo_health_no_frags": (1.0, 1.0, -1.0),    # gather ammunition and health, every kill costs
    "balanced": (0.5, 0.5, 1.0),                 # the target task
}
PRETRAIN_TASKS = ("frags", "health", "ammo_health_no_frags")
TARGET_TASKS = ("balanced",)


class Measurements(NamedTuple):
    """The three measured quantities at one time step."""

    ammo: float
    health: float
    frags: float


def doom_reward(weights: Tuple[float, float, float], previous: Measurements, current: Measurements) -> float:
    """The reward for going from `previous` to `current` under task `weights` (c_ammo, c_health, c_frags)."""
    return float(sum(c * (now - before) / norm
                     for c, now, before, norm in zip(weights, current, previous, NORMALISERS)))


def task_weights(task: str) -> Tuple[float, float, float]:
    from tarp_core.errors import unknown

    if task not in TASK_WEIGHTS:
        raise unknown("doom task", task, tuple(TASK_WEIGHTS))
    return TASK_WEIGHTS[task]
