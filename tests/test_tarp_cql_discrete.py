"""tarp-cql on discrete actions: discrete SAC + CQL(H) heads on tiny real doom data (scripted expert,
the three pretraining weightings), then the CLI chain pretrain -> PPO transfer with its encoder.
Skipped when vizdoom is not installed."""

import json
import math

import numpy as np
import pytest
import torch

from tarp_core.objectives import pretrain_config
from tarp_core.data.offline import OfflineData
from tarp_core.encoders import load_encoder
from tarp_core.envs.doom import ACTION_NAMES
from tarp_core.envs.doom_reward import PRETRAIN_TASKS
from tarp_core.objectives import make_objective
from tarp_core.objectives.trainer import train
from tarp_core.runs.collect import collect
from tarp_core.store import Store

from helpers import Recorder, one_thread  # noqa: F401
from helpers import run_tarp as tarp

pytest.importorskip("vizdoom", reason="vizdoom is not installed (pip install 'tarp[doom]')")

STEPS = 40  # agent steps per collected episode
TINY = {"batch_size": 16, "lr": 1e-3, "log_every": 1, "checkpoint_every": 0, "hidden": 64, "latent": 64,
        "threads": 1, "seed": 0, "augment.shift": 0}
TINY_PPO = {"eval_every": 128, "eval_episodes": 1, "episode_steps": 50, "ppo.buffer_size": 64,
            "ppo.batch_size": 32, "ppo.epochs": 2}


@pytest.fixture(autouse=True)
def _one_thread(one_thread):
    yield


@pytest.fixture(scope="module")
def doom(tmp_path_factory):
    """One episode of each pretraining task in <root>/datasets/doom/<task>-expert.h5 (the CLI's defaults)."""
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("doom-cql")
    files = [collect("doom", task, "expert", 1, out_dir=root / "datasets", seed=i, max_steps=STEPS)
             for i, task in enumerate(PRETRAIN_TASKS)]
    return root, OfflineData.load([str(f) for f in files], frame_stack=4)


def test_discrete_heads_give_one_q_value_per_action(doom):
    _, data = doom
    cfg = pretrain_config("tarp-cql", "doom", TINY)
    assert cfg["cql.alpha"] == 1.0  # appendix D: CQL alpha 1 on Doom
    objective = make_objective("tarp-cql", cfg, data.info)
    batch = data.sample(5, torch.Generator().manual_seed(0), **objective.sample_kwargs)
    z = objective.encoder(batch["obs"])
    q, target_q = objective.critics(z, batch["task"]), objective.target_critics(z, batch["task"])
    logits = objective.policy(z, batch["task"])
    assert q.shape == target_q.shape == (2, 5, len(ACTION_NAMES)) and logits.shape == (1, 5, len(ACTION_NAMES))
    assert torch.allclose(q, target_q) and not any(p.requires_grad for p in objective.target_critics.parameters())
    # Each sample reads its own task's heads: swapping a sample's task changes its Q values.
    other = (batch["task"] + 1) % data.info.num_tasks
    assert not torch.allclose(objective.critics(z, other), q)
    assert 0 < objective.target_entropy < math.log(len(ACTION_NAMES))


def test_loss_falls_and_the_cql_gap_shrinks(doom, tmp_path):
    _, data = doom
    cfg = pretrain_config("tarp-cql", "doom", dict(TINY, steps=30))
    objective = make_objective("tarp-cql", cfg, data.info)
    run = Recorder()
    train(objective, data, cfg, run=run, checkpoint_dir=tmp_path)
    logs = [logged for _, logged in run.logs]
    assert len(logs) == 30 and all(math.isfinite(v) for logged in logs for v in logged.values())
    assert {"cql/critic_loss", "cql/cql_term", "cql/actor_loss", "cql/alpha", "cql/q_data", "cql/entropy"} <= set(logs[-1])

    def mean(key, part):
        return np.mean([logged[key] for logged in part])

    first, last = logs[:5], logs[-5:]
    # The CQL gap logsumexp_a Q(s,a) - Q(s,a_data) starts near log |A| (all Q values alike) and shrinks
    # as Q(s,a_data) rises above the other actions' values (measured 2.38 -> 1.0 in 60 steps).
    assert mean("cql/cql_term", first) == pytest.approx(math.log(len(ACTION_NAMES)), abs=0.2)
    assert mean("cql/cql_term", last) < 0.8 * mean("cql/cql_term", first), (first, last)
    assert mean("cql/q_data", last) > mean("cql/q_data", first) + 0.3, (first, last)
    assert mean("loss", last) < 0.5 * mean("loss", first), (first, last)
    assert mean("cql/critic_loss", last) < mean("cql/critic_loss", first), (first, last)
    # The policy concentrates (entropy below uniform) and the target critics trail the online ones.
    assert mean("cql/entropy", last) < math.log(len(ACTION_NAMES)) - 0.1
    online, target = objective.critics.net.linears[0].weight, objective.target_critics.net.linears[0].weight
    assert not torch.equal(online, target)


def test_the_transferred_encoder_is_the_policys_trained_by_the_actor_loss_alone(doom):
    """As for continuous actions: the critics read frames through an encoder of their own."""
    _, data = doom

    def touched(module):
        return any(p.grad is not None and bool(p.grad.abs().sum() > 0) for p in module.parameters())

    objective = make_objective("tarp-cql", pretrain_config("tarp-cql", "doom", TINY), data.info)
    batch = data.sample(8, torch.Generator().manual_seed(0), **objective.sample_kwargs)
    critic_loss, actor_loss, _, _ = objective.losses(batch)
    critic_loss.backward(retain_graph=True)
    assert touched(objective.critic_encoder) and touched(objective.critics) and not touched(objective.encoder)
    objective.zero_grad(set_to_none=True)
    actor_loss.backward()
    assert touched(objective.encoder) and touched(objective.policy)
    assert not touched(objective.critic_encoder) and not touched(objective.critics)


@pytest.mark.slow
def test_cli_pretrains_on_doom_and_the_encoder_transfers_with_ppo(doom):
    root, _ = doom
    sets = [a for k in ("batch_size", "checkpoint_every", "log_every") for a in ("--set", f"{k}={TINY[k]}")]
    done = tarp(root, "pretrain", "--env", "doom", "--method", "tarp-cql", "--steps", "4", "--set", "threads=1",
                *sets, "--json")
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    store = Store(f"sqlite:///{root / 'runs.db'}")
    pretrain_run = store.get_run(summary["run_id"])
    assert pretrain_run.method == "tarp-cql" and pretrain_run.config["cql.alpha"] == 1.0
    assert sorted(summary["tasks"]) == sorted(PRETRAIN_TASKS)
    _, checkpoint = load_encoder(root / summary["checkpoint"], expect={"image_size": 64, "channels": 1, "frame_stack": 4},
                                 env="doom")
    assert checkpoint["method"] == "tarp-cql"

    overrides = [a for k, v in TINY_PPO.items() for a in ("--set", f"{k}={v}")]
    done = tarp(root, "transfer", "--env", "doom", "--encoder", str(summary["run_id"]), "--steps", "256",
                "--threads", "1", "--json", *overrides)
    assert done.returncode == 0, done.stderr
    [result] = json.loads(done.stdout)
    run = store.get_run(result["run_id"])
    assert run.status == "completed" and run.method == "tarp-cql" and run.parent_id == summary["run_id"]
    assert run.task == "balanced" and "ppo.clip" in run.config
    steps, returns = store.metric_series([run.id], "eval/return")[run.id]
    assert list(steps) == [0, 128, 256] and np.isfinite(returns).all()
