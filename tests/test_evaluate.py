"""An evaluation reports its episodes' mean return and their spread, as both transfer loops log it."""

import gymnasium as gym
import numpy as np
import pytest

from tarp_core.rl.evaluate import evaluate_policy, evaluation_metrics, run_episodes
from tarp_core.runs.transfer import TransferSpec, run
from tarp_core.store import Store


def test_the_spread_is_the_population_std_of_the_episodes_returns():
    env = gym.make("CartPole-v1")
    act = lambda obs, info: int(obs[2] > 0)  # noqa: E731 - push toward the pole's lean: returns vary by seed
    returns = run_episodes(env, act, 5, seed=3)
    result = evaluate_policy(env, act, 5, seed=3)
    assert len(set(returns)) > 1  # the check below needs episodes that differ
    assert result["return"] == pytest.approx(np.mean(returns))
    assert result["return_std"] == pytest.approx(np.std(returns)) and result["return_std"] > 0
    assert "success" not in result
    assert evaluation_metrics([(1.0, True), (3.0, False)], has_success=True) == {
        "return": 2.0, "return_std": 1.0, "success": 0.5}


def test_an_off_policy_transfer_logs_each_evaluations_spread(tmp_path):
    store = Store(f"sqlite:///{tmp_path}/runs.db")
    overrides = {"steps": 200, "sac.initial_steps": 100, "eval_every": 100, "eval_episodes": 3, "sac.hidden": 32,
                 "sac.batch_size": 16, "eval_episode_steps": 20}
    [outcome] = run(TransferSpec("dmc", "oracle", task="run", seeds=(0,), overrides=overrides,
                                 workspace=tmp_path), store)
    steps, spread = store.metric_series([outcome.run_id], "eval/return_std")[outcome.run_id]
    _, mean = store.metric_series([outcome.run_id], "eval/return")[outcome.run_id]
    assert list(steps) == [0, 100, 200]
    assert all(s >= 0 for s in spread) and any(s > 0 for s in spread)  # three episodes from different starts
    assert len(mean) == len(spread)
