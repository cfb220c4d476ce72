"""`--env gym:<id>`: any gymnasium env that renders rgb_array, through tarp's pixel pipeline, end to end."""

import json

import gymnasium as gym
import h5py
import numpy as np
import pytest
import torch

from helpers import run_tarp
from tarp_core.envs import env_options, get_suite, make
from tarp_core.errors import BadInput
from tarp_core.policies import get_expert


class Reach(gym.Env):
    """A one-dimensional reach with a goal: reports is_success, renders a bar (a real env for the success path)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(self, render_mode=None):
        self.render_mode = render_mode
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.action_space = gym.spaces.Box(-0.5, 0.5, (1,), np.float32)
        self.x = 0.0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = float(self.np_random.uniform(-0.5, 0.0))
        return np.array([self.x], np.float32), {"is_success": False}

    def step(self, action):
        self.x = float(np.clip(self.x + float(np.asarray(action).ravel()[0]), -1.0, 1.0))
        success = self.x > 0.8
        return np.array([self.x], np.float32), float(self.x), success, False, {"is_success": success}

    def render(self):
        frame = np.zeros((40, 80, 3), np.uint8)
        frame[:, : int((self.x + 1) * 40)] = (200, 60, 20)
        return frame


gym.register(id="TarpTestReach-v0", entry_point=Reach, max_episode_steps=20)


@pytest.mark.parametrize("env_id", ["CartPole-v1", "Pendulum-v1"])
def test_pixels_state_reward_and_ends_are_the_gymnasium_envs(env_id):
    suite = get_suite(f"gym:{env_id}")
    assert suite.tasks == (env_id,) and suite.target_tasks == (env_id,)
    assert suite.discrete == (env_id == "CartPole-v1")
    env = make(f"gym:{env_id}", env_id, seed=3)
    plain = gym.make(env_id)
    try:
        assert env.observation_space.shape == (9, 64, 64) and env.distractors == "none"
        obs, info = env.reset(seed=7)
        plain_obs, _ = plain.reset(seed=7)
        assert obs.dtype == np.uint8 and obs.shape == (9, 64, 64) and obs.std() > 0
        assert np.array_equal(info["state"], plain_obs.astype(np.float32)) and info["background_id"] == -1
        assert "success" not in info  # these envs report none
        env.action_space.seed(0)
        for _ in range(40):
            action = env.action_space.sample()
            obs, reward, terminated, truncated, info = env.step(action)
            plain_obs, plain_reward, plain_term, plain_trunc, _ = plain.step(action)
            assert np.array_equal(info["state"], plain_obs.astype(np.float32)) and reward == float(plain_reward)
            assert (terminated, truncated) == (plain_term, plain_trunc)
            if terminated or truncated:
                break
    finally:
        env.close(), plain.close()


def test_settings_state_observation_and_success():
    env = make("gym:TarpTestReach-v0", "TarpTestReach-v0", seed=0, image_size=16, frame_stack=2, action_repeat=2)
    try:
        obs, info = env.reset(seed=1)
        assert obs.shape == (6, 16, 16) and info["success"] == 0.0
        x0 = info["state"][0]
        obs, reward, terminated, _, info = env.step(np.array([0.25], np.float32))
        assert info["state"][0] == pytest.approx(x0 + 0.5)  # the action repeated twice ...
        assert reward == pytest.approx((x0 + 0.25) + (x0 + 0.5), abs=1e-6)  # ... and the rewards summed
        assert not terminated and info["success"] == 0.0
        assert not np.array_equal(obs[:3], obs[3:])  # two frames, oldest first: the bar grew
        while not terminated:
            obs, reward, terminated, truncated, info = env.step(np.array([0.25], np.float32))
            assert not truncated
        assert info["success"] == 1.0 and info["state"][0] > 0.8
    finally:
        env.close()
    state_env = make("gym:TarpTestReach-v0", "TarpTestReach-v0", seed=0, observation="state")
    try:
        obs, info = state_env.reset(seed=1)
        assert state_env.observation_space.shape == (1,) and np.array_equal(obs, info["state"])
    finally:
        state_env.close()


def test_bad_names_and_settings_are_one_line_errors():
    with pytest.raises(BadInput, match="did you mean gym:CartPole-v1"):
        get_suite("gym:CartPol-v1")
    with pytest.raises(BadInput, match="gym:<gymnasium id>"):
        get_suite("gym")
    with pytest.raises(BadInput, match="no expert"):
        get_expert("gym:CartPole-v1", "CartPole-v1")
    with pytest.raises(BadInput, match="env.image_size, env.frame_stack"):
        env_options({"env.size": 3})
    with pytest.raises(BadInput, match="positive integer"):
        env_options({"env.frame_stack": 0})
    assert env_options({"env.image_size": 32, "lr": 1.0}) == ({"image_size": 32}, {"lr": 1.0})


def test_collect_with_env_settings(tmp_path):
    out = tmp_path / "pendulum.h5"
    done = run_tarp(tmp_path, "collect", "--env", "gym:Pendulum-v1", "--policy", "random", "--episodes", "2",
                    "--max-steps", "12", "--set", "env.image_size=32", "--set", "env.frame_stack=2", "--out", str(out))
    assert done.returncode == 0, done.stderr
    with h5py.File(out) as f:
        assert f["episode_00000/observations"].shape == (13, 32, 32, 3)
        assert f.attrs["suite"] == "gym:Pendulum-v1" and f.attrs["task"] == "Pendulum-v1"
        assert f.attrs["frame_stack"] == 2 and f.attrs["distractors"] == "none"
        assert f["episode_00000/infos/state"].shape == (13, 3)
    bad = run_tarp(tmp_path, "collect", "--env", "gym:Pendulum-v1", "--policy", "random", "--set", "lr=3")
    assert bad.returncode == 2 and "env.image_size" in bad.stderr and "Traceback" not in bad.stderr


def test_collect_pretrain_transfer_end_to_end(tmp_path):
    """Pendulum (Box actions: SAC) and CartPole (Discrete: PPO), each collect -> pretrain -> transfer, tiny,
    at the image size and frame stack the user set on collection, carried through every step."""
    settings = ["--set", "env.image_size=32", "--set", "env.frame_stack=2"]
    runs = {}
    for env_id, method in (("Pendulum-v1", "tarp-v"), ("CartPole-v1", "tarp-bc")):
        env = f"gym:{env_id}"
        done = run_tarp(tmp_path, "collect", "--env", env, "--policy", "random", "--episodes", "2", "--max-steps",
                        "30", "--json", *settings)
        assert done.returncode == 0, done.stderr
        data = json.loads(done.stdout)[0]["path"]
        done = run_tarp(tmp_path, "pretrain", "--env", env, "--method", method, "--data", data, "--steps", "4",
                        "--set", "batch_size=8", "--allow-target-data", "--json")
        assert done.returncode == 0, done.stderr
        result = json.loads(done.stdout)
        assert (result["image_size"], result["frame_stack"]) == (32, 2)  # the data's, not the suite's 64 and 3
        spec = torch.load(tmp_path / result["checkpoint"], weights_only=True)["spec"]
        assert (spec["image_size"], spec["frame_stack"]) == (32, 2)
        runs[env_id] = result["run_id"]
        hint = run_tarp(tmp_path, "pretrain", "--env", env, "--method", method, "--data", data, "--steps", "4",
                        "--set", "batch_size=8", "--allow-target-data", "--out", str(tmp_path / f"again-{env_id}"))
        assert hint.returncode == 0 and "--set env.image_size=32 --set env.frame_stack=2" in hint.stdout
    sac_args = ["transfer", "--env", "gym:Pendulum-v1", "--encoder", str(runs["Pendulum-v1"]),
                "--steps", "60", "--set", "sac.initial_steps=20", "--set", "sac.batch_size=8",
                "--set", "eval_every=60", "--set", "eval_episodes=1", "--set", "episode_steps=30", "--json"]
    refused = run_tarp(tmp_path, *sac_args)  # the suite's 64x64, 3-frame env does not fit the encoder
    assert refused.returncode == 2 and "pass --set env.image_size=32 --set env.frame_stack=2" in refused.stderr
    sac = run_tarp(tmp_path, *sac_args, *settings)
    assert sac.returncode == 0, sac.stderr
    assert np.isfinite(json.loads(sac.stdout)[0]["final_return"])
    ppo = run_tarp(tmp_path, "transfer", "--env", "gym:CartPole-v1", "--encoder", str(runs["CartPole-v1"]),
                   "--steps", "64", "--set", "ppo.buffer_size=32", "--set", "ppo.batch_size=16",
                   "--set", "ppo.epochs=1", "--set", "eval_every=64", "--set", "eval_episodes=1",
                   "--set", "episode_steps=30", "--json", *settings)
    assert ppo.returncode == 0, ppo.stderr
    assert np.isfinite(json.loads(ppo.stdout)[0]["final_return"])
    scratch = run_tarp(tmp_path, *sac_args[:4], "scratch", *sac_args[5:], *settings)  # no encoder: the settings decide
    assert scratch.returncode == 0, scratch.stderr
    recorded = json.loads(run_tarp(tmp_path, "runs", "list", "--kind", "transfer", "--json").stdout)
    assert {r["config"]["env.image_size"] for r in recorded} == {32} and len(recorded) == 3
