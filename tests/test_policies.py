"""Behaviour policies and the shipped experts."""

import numpy as np
import pytest

from tarp_core.envs import make
from tarp_core.errors import BadInput
from tarp_core.policies import make_policy, policy_name
from tarp_core.policies.expert import expert_path


@pytest.fixture(scope="module")
def env():
    e = make("dmc", "walk", seed=0, observation="state")
    yield e
    e.close()


@pytest.mark.parametrize("spec,message", [("greedy", "accepted: expert, random"), ("noisy:abc", "needs a number"),
                                          ("noisy:-1", ">= 0"), ("checkpoint:/no/such.pt", "no expert weights")])
def test_bad_policy_specs_name_the_problem(env, spec, message):
    with pytest.raises(BadInput, match=message):
        make_policy(spec, suite="dmc", task="walk", env=env)


def test_noisy_policy_stays_in_bounds_and_differs_from_the_expert(env):
    expert = make_policy("expert", "dmc", "walk", env)
    noisy = make_policy("noisy:0.5", "dmc", "walk", env, seed=3)
    obs, info = env.reset(seed=0)
    a, b = expert.act(obs, info), noisy.act(obs, info)
    assert np.all(np.abs(b) <= 1.0) and not np.allclose(a, b)
    assert policy_name("noisy:0.5") == "noisy0.5"


# The bar on the 1000-step episode return; a short test checks one episode per task.
THRESHOLDS = {"stand": 800, "walk": 700, "walk_back": 500, "run": 350}


@pytest.mark.parametrize("task", sorted(THRESHOLDS))
def test_shipped_expert_does_its_task(task):
    if not expert_path("dmc", task).is_file():
        pytest.fail(f"no shipped expert weights for dmc/{task}")
    from tarp_core.rl.evaluate import run_episodes

    env = make("dmc", task, seed=123, observation="state")
    policy = make_policy("expert", "dmc", task, env)
    (ret,) = run_episodes(env, policy.act, episodes=1, seed=123)
    assert ret >= 0.9 * THRESHOLDS[task], f"{task} expert returned {ret:.1f}"
