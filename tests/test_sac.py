"""SAC learns, and lockstep members learn independently."""

import numpy as np
import pytest
import torch

from tarp_core.config import expert_config, sac_config
from tarp_core.rl.sac import SAC


def test_lockstep_members_learn_their_own_one_step_task():
    # A one-step task per member: reward = -|a - target|^2, no bootstrapping (discount 0).
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    targets = torch.tensor([[0.5, -0.5], [-0.6, 0.3]])
    config = expert_config({"sac.hidden": 64, "sac.initial_temperature": 0.01})
    sac = SAC(feature_dim=3, action_dim=2, config=config, members=2)
    obs = torch.zeros(2, 128, 3)
    error_before = (sac.act(torch.zeros(2, 3), deterministic=True) - targets).pow(2).sum(-1)
    for _ in range(600):
        action = torch.from_numpy(rng.uniform(-1, 1, (2, 128, 2)).astype(np.float32))
        reward = -(action - targets[:, None]).pow(2).sum(-1)
        sac.update(obs, action, reward, torch.zeros(2, 128), obs)
    error_after = (sac.act(torch.zeros(2, 3), deterministic=True) - targets).pow(2).sum(-1)
    assert (error_after < 0.05).all(), error_after
    assert (error_after < error_before).all()


def test_update_reports_finite_losses_and_moves_the_target_critic():
    torch.manual_seed(1)
    config = expert_config({"sac.hidden": 32})
    sac = SAC(feature_dim=4, action_dim=2, config=config)
    before = [p.clone() for p in sac.critic_target.parameters()]
    obs = torch.randn(1, 16, 4)
    metrics = sac.update(obs, torch.rand(1, 16, 2) * 2 - 1, torch.randn(1, 16), torch.full((1, 16), 0.99), obs)
    assert all(torch.isfinite(v) for v in metrics.values())
    assert any(not torch.equal(a, b) for a, b in zip(before, sac.critic_target.parameters()))
    assert not any(p.requires_grad is False for p in sac.critic.parameters())  # re-enabled after the actor step


@pytest.mark.parametrize("train_encoder", [False, True])
def test_encoder_is_trained_by_the_critic_only_when_asked(train_encoder):
    from tarp_core.nets import ConvEncoder

    encoder = ConvEncoder()
    sac = SAC(encoder.latent, 6, sac_config("dmc", overrides={"sac.hidden": 32}), encoder=encoder,
              train_encoder=train_encoder)
    weights = [p.clone() for p in encoder.parameters()]
    obs = torch.randint(0, 255, (1, 4, 9, 64, 64), dtype=torch.uint8)
    sac.update(obs, torch.zeros(1, 4, 6), torch.ones(1, 4), torch.ones(1, 4), obs)
    changed = any(not torch.equal(a, b) for a, b in zip(weights, encoder.parameters()))
    assert changed == train_encoder


def test_a_trained_encoder_learns_at_its_own_rate():
    """sac.encoder_lr is the encoder's learning rate (it once trained at sac.lr whatever it said)."""
    from tarp_core.nets import ConvEncoder

    config = sac_config("dmc", overrides={"sac.hidden": 32, "sac.lr": 3e-4, "sac.encoder_lr": 1e-5})
    encoders = [ConvEncoder(), ConvEncoder()]
    sac = SAC(256, 6, config, members=2, encoder=encoders, train_encoder=True, member_seeds=[0, 1])
    groups = sac.critic_opt.param_groups
    assert [g["lr"] for g in groups] == [3e-4, 1e-5]
    encoder_params = {id(p) for e in encoders for p in e.parameters()}
    assert {id(p) for p in groups[1]["params"]} == encoder_params
    assert not encoder_params & {id(p) for p in groups[0]["params"]}


def test_a_member_state_moves_between_batches_of_any_size():
    """member_state(m) of a 3-member SAC loads into a lone SAC (and back) with identical updates after."""
    config = expert_config({"sac.hidden": 32})
    batch = SAC(4, 2, config, members=3, member_seeds=[0, 1, 2])
    obs = torch.randn(3, 16, 4)
    batch.update(obs, torch.rand(3, 16, 2) * 2 - 1, torch.randn(3, 16), torch.full((3, 16), 0.99), obs)
    lone = SAC(4, 2, config, members=1, member_seeds=[9])
    lone.load_member_state(0, batch.member_state(1))
    state = lone.member_state(0)
    assert all(torch.equal(state["weights"][k], v) for k, v in batch.member_state(1)["weights"].items())
    a = lone.update(obs[1:2], torch.zeros(1, 16, 2), torch.ones(1, 16), torch.ones(1, 16), obs[1:2])
    b = batch.update(obs, torch.zeros(3, 16, 2), torch.ones(3, 16), torch.ones(3, 16), obs)
    assert torch.allclose(a["critic_loss"][0], b["critic_loss"][1])
