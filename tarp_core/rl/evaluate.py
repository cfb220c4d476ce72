"""Evaluation episodes: mean return of a policy function over fresh episodes."""

from typing import Callable, List

import numpy as np


def run_episodes(env, act: Callable, episodes: int, seed: int) -> List[float]:
    """Returns of `episodes` episodes; `act(obs, info) -> action` must be deterministic for evaluation."""
    returns = []
    for k in range(episodes):
        obs, info = env.reset(seed=seed + k)
        done, total = False, 0.0
        while not done:
            obs, reward, terminated, truncated, info = env.step(act(obs, info))
            total += reward
            done = terminated or truncated
        returns.append(total)
    return returns


def mean_return(env, act: Callable, episodes: int, seed: int) -> float:
    return float(np.mean(run_episodes(env, act, episodes, seed)))
