"""PPO runs resume: the loop's state, saved mid-episode and mid-rollout and restored into fresh networks
and a fresh env, continues to exactly what the uninterrupted loop does; a Doom transfer killed with SIGKILL
after a checkpoint resumes (`tarp transfer --resume`) to the rows of an uninterrupted one."""

import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from helpers import REPO, kill_after_checkpoints, one_thread  # noqa: F401 - fixture
from tarp_core.config import ppo_config
from tarp_core.encoders import atomic_save, load_weights
from tarp_core.errors import BadInput
from tarp_core.rl.ppo import PPO, Loop, Rollout
from tarp_core.rl.resume_state import RESUME_FILE
from tarp_core.runs.transfer.learners import checkpoint_folder
from tarp_core.store import Store

CONFIG = ppo_config("doom", "small", {"ppo.buffer_size": 256, "ppo.batch_size": 64, "ppo.hidden": 32,
                                      "ppo.epochs": 2})


@pytest.fixture(autouse=True)
def _one_thread(one_thread):  # noqa: F811
    yield


def observe(obs, info):
    return np.asarray(obs, np.float32)


def cartpole_loop(init_seed: int):
    torch.manual_seed(init_seed)  # the networks' initial weights
    return Loop(gym.make("CartPole-v1"), PPO(4, 2, CONFIG), observe, Rollout(256, (4,), np.float32), seed=3)


def test_a_restored_loop_continues_exactly_as_the_uninterrupted_one(tmp_path):
    whole_log = []
    whole = cartpole_loop(0)
    whole.run(1500, log=lambda step, metrics: whole_log.append((step, metrics)))

    saved = {}
    first = cartpole_loop(0)
    first.run(1500, checkpoint=lambda state: saved.setdefault(state["env_steps"], atomic_save(
        state, tmp_path / f"state-{state['env_steps']}.pt")), checkpoint_every=700)
    assert sorted(saved) == [700, 1400]  # none at the last step: the run is done there
    state = load_weights(saved[700])  # as a resumed run reads it: weights only
    assert state["episode_actions"] and 0 < state["rollout"]["n"] < 256  # mid-episode and mid-rollout

    resumed_log = []
    resumed = cartpole_loop(99)  # other initial weights: the state must replace them
    resumed.restore(state)
    assert resumed.run(1500, log=lambda step, metrics: resumed_log.append((step, metrics))) == 1500
    assert resumed_log == [(step, m) for step, m in whole_log if step > 700]
    for name, value in whole.ppo.state_dict().items():
        assert torch.equal(value, resumed.ppo.state_dict()[name]), name
    assert resumed.ppo.updates == whole.ppo.updates == 1500 // 256
    assert resumed.episode == whole.episode and resumed.episode_actions == whole.episode_actions


def test_a_state_the_env_does_not_come_back_to_is_refused(tmp_path):
    saved = []
    cartpole_loop(0).run(800, checkpoint=saved.append, checkpoint_every=700)
    state = dict(saved[0], episode_actions=[1 - a for a in saved[0]["episode_actions"]])  # another episode
    with pytest.raises(BadInput, match="did not come back to its checkpointed state"):
        cartpole_loop(0).restore(state)


DOOM_TINY = ["--steps", "768", "--set", "eval_every=256", "--set", "eval_episodes=1", "--set", "episode_steps=40",
             "--set", "checkpoint_every=128", "--set", "ppo.buffer_size=64", "--set", "ppo.batch_size=32",
             "--set", "ppo.epochs=2", "--threads", "1"]


def _cli(cwd, *args):
    env = dict(os.environ, TARP_DB=f"sqlite:///{Path(cwd) / 'runs.db'}")
    env["PYTHONPATH"] = str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")
    return [sys.executable, "-m", "tarp_cli", "transfer", *args], env


def rows(store, run_id):
    return sorted((m.step, m.key, m.value) for m in store.metrics(run_id))


def test_a_killed_doom_transfer_resumes_to_the_rows_of_an_uninterrupted_one(tmp_path):
    """Scratch: the encoder PPO trains, a rollout of uint8 frames, the RAD shift's draws."""
    pytest.importorskip("vizdoom", reason="vizdoom is not installed (pip install 'tarp[doom]')")
    args = ["--env", "doom", "--encoder", "scratch", "--seeds", "2", *DOOM_TINY]
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    whole.mkdir(), killed.mkdir()
    command, env = _cli(whole, *args)
    done = subprocess.run(command, cwd=whole, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]

    command, env = _cli(killed, *args)
    kill_after_checkpoints(command, killed, env, count=1, jitter_s=1.0)

    [run] = Store(f"sqlite:///{killed}/runs.db", abandoned_after_s=0.0).list_runs(kind="transfer")
    assert run.status == "abandoned"
    command, env = _cli(killed, "--resume", str(run.id), "--threads", "1", "--json")
    env["TARP_ABANDONED_AFTER_S"] = "0"
    resumed = subprocess.run(command, cwd=killed, env=env, capture_output=True, text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert [r["run_id"] for r in json.loads(resumed.stdout)] == [run.id]

    store, reference = Store(f"sqlite:///{killed}/runs.db"), Store(f"sqlite:///{whole}/runs.db")
    [ref] = reference.list_runs(kind="transfer")
    assert store.get_run(run.id).status == "completed"
    assert rows(store, run.id) == rows(reference, ref.id)
    assert [r for r in rows(store, run.id) if r[1] == "eval/return"][-1][0] == 768
    folder = checkpoint_folder(killed / "checkpoints", store, run.id)
    assert not (folder / RESUME_FILE).exists() and (folder / "agent.pt").is_file()
