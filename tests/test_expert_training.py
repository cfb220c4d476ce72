"""State-based expert training: weights saved, better-only replacement, resumable training state."""

import torch

from tarp_core.config import expert_config
from tarp_core.policies.expert import load_expert_file
from tarp_core.rl.expert_training import train_experts

TINY = {"steps": 300, "sac.initial_steps": 200, "eval_every": 150, "eval_episodes": 1, "sac.hidden": 32,
        "sac.batch_size": 32}


def test_training_saves_weights_and_continues_from_its_state(tmp_path, monkeypatch):
    import tarp_core.rl.expert_training as module

    monkeypatch.setattr(module, "mean_return", lambda env, act, episodes, seed: float(seed))  # eval: step-based
    state = tmp_path / "state" / "train.pt"
    result = train_experts("dmc", ["stand"], expert_config(TINY), tmp_path / "w", state_path=state)
    assert result["stand"]["agent_steps"] == 300 and load_expert_file(result["stand"]["path"]).eval_return > 0
    saved = torch.load(state, weights_only=False)
    assert saved["step"] == 300 and saved["replay"]["size"] == 300

    longer = train_experts("dmc", ["stand"], expert_config(dict(TINY, steps=450)), tmp_path / "w", state_path=state)
    assert torch.load(state, weights_only=False)["step"] == 450  # continued from 300, not from 0
    assert longer["stand"]["agent_steps"] == 450


def test_a_worse_expert_does_not_replace_a_better_one(tmp_path, monkeypatch):
    import tarp_core.rl.expert_training as module

    monkeypatch.setattr(module, "mean_return", lambda env, act, episodes, seed: 100.0)
    train_experts("dmc", ["walk"], expert_config(TINY), tmp_path)
    monkeypatch.setattr(module, "mean_return", lambda env, act, episodes, seed: 50.0)
    result = train_experts("dmc", ["walk"], expert_config(TINY), tmp_path)
    assert result["walk"]["eval_return"] == 100.0
    assert load_expert_file(tmp_path / "dmc-walk.pt").eval_return == 100.0
