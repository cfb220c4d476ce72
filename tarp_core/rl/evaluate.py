"""Evaluation episodes: mean return, its spread over the episodes, and success rate (where the env reports
one) of a policy function."""

from typing import Callable, Dict, List, Tuple

import numpy as np


def _episodes(env, act: Callable, episodes: int, seed: int) -> List[Tuple[float, bool]]:
    """(return, succeeded) of each episode; `act(obs, info) -> action` must be deterministic for evaluation.

    An episode succeeded if any of its steps reported info["success"] (Meta-World's convention)."""
    results = []
    for k in range(episodes):
        obs, info = env.reset(seed=seed + k)
        done, total, success = False, 0.0, False
        while not done:
            obs, reward, terminated, truncated, info = env.step(act(obs, info))
            total += reward
            success = success or bool(info.get("success", False))
            done = terminated or truncated
        results.append((total, success))
    return results


def run_episodes(env, act: Callable, episodes: int, seed: int) -> List[float]:
    """Returns of `episodes` episodes from seeds seed, seed + 1, ..."""
    return [ret for ret, _ in _episodes(env, act, episodes, seed)]


def mean_return(env, act: Callable, episodes: int, seed: int) -> float:
    return float(np.mean(run_episodes(env, act, episodes, seed)))


def evaluation_metrics(results: List[Tuple[float, bool]], has_success: bool = False) -> Dict[str, float]:
    """{"return": mean return, "return_std": the episodes' spread (population standard deviation)} plus
    {"success": fraction of successful episodes} when `has_success`, of `(return, succeeded)` pairs."""
    returns = [r for r, _ in results]
    out = {"return": float(np.mean(returns)), "return_std": float(np.std(returns))}
    if has_success:
        out["success"] = float(np.mean([s for _, s in results]))
    return out


def evaluate_policy(env, act: Callable, episodes: int, seed: int, has_success: bool = False) -> Dict[str, float]:
    """`evaluation_metrics` of `episodes` episodes from seeds seed, seed + 1, ..."""
    return evaluation_metrics(_episodes(env, act, episodes, seed), has_success)
