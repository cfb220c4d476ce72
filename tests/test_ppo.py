"""PPO: GAE against hand-computed values, the paper's preset, and learning on a real (tiny) task."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from tarp_core.config import ppo_config
from tarp_core.errors import BadInput
from tarp_core.rl.evaluate import mean_return
from tarp_core.rl.ppo import PPO, Rollout, gae, train


def test_gae_matches_hand_computed_values():
    # t=2: 2 + 0.9*3 - 1 = 3.7; t=1 ends its episode: 0 - 0.2 = -0.2;
    # t=0: (1 + 0.9*0.2 - 0.5) + 0.9*0.8*(-0.2) = 0.536
    advantages, returns = gae(np.array([1.0, 0.0, 2.0]), np.array([0.5, 0.2, 1.0], np.float32),
                              np.array([0, 1, 0]), last_value=3.0, gamma=0.9, lam=0.8)
    assert advantages == pytest.approx([0.536, -0.2, 3.7])
    assert returns == pytest.approx([1.036, 0.0, 4.7])


def test_preset_is_the_papers_vizdoom_table():
    config = ppo_config("doom")
    assert {k: config[k] for k in ("ppo.lr", "ppo.epochs", "ppo.buffer_size", "ppo.batch_size", "ppo.gae_lambda",
                                   "ppo.entropy_coef", "ppo.gamma", "ppo.hidden", "ppo.clip", "ppo.value_coef",
                                   "ppo.max_grad_norm")} == {
        "ppo.lr": 3e-4, "ppo.epochs": 10, "ppo.buffer_size": 2048, "ppo.batch_size": 256, "ppo.gae_lambda": 0.95,
        "ppo.entropy_coef": 4e-3, "ppo.gamma": 0.99, "ppo.hidden": 256, "ppo.clip": 0.2, "ppo.value_coef": 0.5,
        "ppo.max_grad_norm": 0.5}
    assert ppo_config("doom", "paper", {"ppo.epochs": 3})["ppo.epochs"] == 3
    with pytest.raises(BadInput, match="unknown hyperparameter 'ppo.epoch'"):
        ppo_config("doom", "small", {"ppo.epoch": 3})
    with pytest.raises(BadInput, match="unknown size preset 'huge'"):
        ppo_config("doom", "huge")


def test_ppo_learns_cartpole_from_its_state():
    torch.manual_seed(0)
    torch.set_num_threads(1)
    config = ppo_config("doom", "small", {"ppo.buffer_size": 512, "ppo.batch_size": 128, "ppo.hidden": 64})
    env, eval_env = gym.make("CartPole-v1"), gym.make("CartPole-v1")
    ppo = PPO(4, 2, config)

    def observe(obs, info):
        return np.asarray(obs, np.float32)

    def policy(obs, info):
        return ppo.act(observe(obs, info), deterministic=True)[0]

    before = mean_return(eval_env, policy, 5, seed=100)
    logs = []
    steps = train(env, ppo, observe, 12_000, Rollout(512, (4,), np.float32), seed=0,
                  log=lambda step, metrics: logs.append(metrics))
    after = mean_return(eval_env, policy, 5, seed=100)
    assert steps == 12_000 and ppo.updates == 12_000 // 512
    assert after >= 200 and after > before + 100, (before, after)  # untrained: about 10-90
    losses = [m for m in logs if "ppo/entropy" in m]
    assert losses[-1]["ppo/entropy"] < losses[0]["ppo/entropy"]  # the policy became more decided


@pytest.mark.parametrize("augment", ["shift", "none"])
def test_an_encoder_ppo_trains_sees_shifted_frames_in_its_updates_only(augment):
    """RAD: each minibatch of frames through a trained encoder is randomly shifted (ppo.augment=shift); acting
    reads the frames as they are, and heads over features (frozen, oracle) are never shifted."""
    from tarp_core.nets import ConvEncoder

    torch.manual_seed(0)
    encoder = ConvEncoder(image_size=64, in_channels=4, frame_stack=4)
    config = ppo_config("doom", "small", {"ppo.buffer_size": 32, "ppo.batch_size": 16, "ppo.epochs": 1,
                                          "ppo.augment": augment})
    ppo = PPO(encoder.latent, 3, config, encoder=encoder)
    rollout = Rollout(32, (4, 64, 64), np.uint8)
    frames = torch.randint(0, 255, (32, 4, 64, 64), dtype=torch.uint8)
    for i in range(32):
        rollout.add(frames[i], i % 3, -1.1, 0.0, float(i % 2), i == 31)
    rollout.finish(0.0, 0.99, 0.95)
    seen = []
    hook = encoder.register_forward_hook(lambda module, args, out: seen.append(args[0].clone()))
    ppo.act(frames[0])
    ppo.update(rollout, torch.Generator().manual_seed(1))
    hook.remove()
    assert torch.equal(seen[0][0], frames[0])  # acting: the frame as it is
    rows = {tuple(frames[i].flatten()[:4096:97].tolist()) for i in range(32)}
    batches = torch.cat(seen[1:])
    as_stored = sum(tuple(b.flatten()[:4096:97].tolist()) in rows for b in batches)
    if augment == "none":
        assert as_stored == len(batches) == 32
    else:  # a sample is left in place with probability 1/81 (a shift of 0 rows and 0 columns)
        assert as_stored <= 2
    assert PPO(8, 3, config).shift == 0  # no encoder: features, never shifted
