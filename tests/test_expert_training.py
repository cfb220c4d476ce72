"""State-based expert training: weights saved, better-only replacement, resumable training state."""

import pytest
import torch

from tarp_core.config import expert_config
from tarp_core.errors import BadInput
from tarp_core.policies.expert import load_expert_file
from tarp_core.rl.expert_training import train_experts
from tarp_core.runs.expert import open_expert_run, state_envs
from tarp_core.store import Store
from tarp_core.encoders import load_weights

TINY = {"steps": 300, "sac.initial_steps": 200, "eval_every": 150, "eval_episodes": 1, "sac.hidden": 32,
        "sac.batch_size": 32}
DMC = state_envs("dmc")  # the run layer's envs of the suite, observing the state


def test_training_saves_weights_and_only_its_own_run_continues_its_state(tmp_path, monkeypatch):
    import tarp_core.rl.expert_training as module

    calls = []

    def killed_at_the_second_evaluation(env, act, episodes, seed):
        calls.append(seed)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return float(seed)  # eval: step-based

    monkeypatch.setattr(module, "mean_return", killed_at_the_second_evaluation)
    store = Store(f"sqlite:///{tmp_path / 'runs.db'}")
    config = expert_config(TINY)
    default = tmp_path / "state" / "train.pt"
    run, state = open_expert_run(store, default, config, explicit=False, suite="dmc", tasks=["stand"], seed=0)
    assert state == default
    with pytest.raises(KeyboardInterrupt), run:
        train_experts("dmc", ["stand"], config, tmp_path / "w", run=run, state_path=state, make_env=DMC)
    assert store.get_run(run.id).status == "interrupted"
    assert load_weights(state)["step"] == 150

    # Other settings, or another store, never continue it.
    with pytest.raises(BadInput, match="with another config"):
        open_expert_run(store, default, expert_config(dict(TINY, steps=450)), explicit=True, suite="dmc",
                        tasks=["stand"], seed=0)
    with pytest.raises(BadInput, match="belongs to run 1 of store .*, not an unrecorded run of no store"):
        train_experts("dmc", ["stand"], config, tmp_path / "w", state_path=state, make_env=DMC)
    other = Store(f"sqlite:///{tmp_path / 'other.db'}")
    fresh, fresh_state = open_expert_run(other, default, config, explicit=False, suite="dmc", tasks=["stand"], seed=0)
    assert fresh_state == tmp_path / f"state-run1-{other.uid[:8]}" / "train.pt"
    fresh.finish("interrupted")
    with pytest.raises(BadInput, match="not of this store"):
        open_expert_run(other, default, config, explicit=True, suite="dmc", tasks=["stand"], seed=0)

    # The same settings in the same store continue the same run from step 150.
    calls.clear()
    monkeypatch.setattr(module, "mean_return", lambda env, act, episodes, seed: float(seed))
    again, state = open_expert_run(store, default, config, explicit=False, suite="dmc", tasks=["stand"], seed=0)
    assert again.id == run.id and state == default
    with again:
        result = train_experts("dmc", ["stand"], config, tmp_path / "w", run=again, state_path=state, make_env=DMC)
    assert result["stand"]["agent_steps"] == 300 and load_expert_file(result["stand"]["path"]).eval_return > 0
    saved = load_weights(state)
    assert saved["step"] == 300 and saved["replay"]["size"] == 300
    assert store.get_run(run.id).status == "completed" and len(store.list_runs(kind="expert")) == 1
    assert [m.step for m in store.metrics(run.id, "stand/eval_return")] == [150, 300]


def test_a_worse_expert_does_not_replace_a_better_one(tmp_path, monkeypatch):
    import tarp_core.rl.expert_training as module

    monkeypatch.setattr(module, "mean_return", lambda env, act, episodes, seed: 100.0)
    train_experts("dmc", ["walk"], expert_config(TINY), tmp_path, make_env=DMC)
    monkeypatch.setattr(module, "mean_return", lambda env, act, episodes, seed: 50.0)
    result = train_experts("dmc", ["walk"], expert_config(TINY), tmp_path, make_env=DMC)
    assert result["walk"]["eval_return"] == 100.0
    assert load_expert_file(tmp_path / "dmc-walk.pt").eval_return == 100.0
