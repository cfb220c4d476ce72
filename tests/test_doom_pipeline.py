"""The doom suite end to end at tiny scale with the real game: scripted-expert data of the three
pretraining weightings -> TARP-BC with categorical heads -> PPO on the target weighting, with the
pretrained encoder frozen and finetuned. Skipped when vizdoom is not installed."""

import json

import numpy as np
import pytest
import torch

from tarp_core.config import ppo_config
from tarp_core.data.hdf5 import open_dataset
from tarp_core.data.offline import OfflineData
from tarp_core.encoders import load_encoder
from tarp_core.envs.doom import ACTION_NAMES
from tarp_core.runs.transfer.learners import checkpoint_folder
from tarp_core.envs.doom_reward import PRETRAIN_TASKS
from tarp_core.errors import BadInput
from tarp_core.runs.pretrain import PretrainSpec
from tarp_core.runs.pretrain import run as pretrain_run
from tarp_core.runs.transfer.learners import train_ppo as ppo_transfer
from tarp_core.runs.collect import collect
from tarp_core.store import Store
from tarp_core.encoders import load_weights

from helpers import run_tarp as tarp

pytest.importorskip("vizdoom", reason="vizdoom is not installed (pip install 'tarp[doom]')")

STEPS = 40  # agent steps per collected episode
TINY_PRETRAIN = {"steps": 30, "batch_size": 16, "lr": 1e-3, "log_every": 1, "checkpoint_every": 30, "threads": 1}
TINY_PPO = {"steps": 256, "eval_every": 128, "eval_episodes": 1, "episode_steps": 50, "ppo.buffer_size": 64,
            "ppo.batch_size": 32, "ppo.epochs": 2}


@pytest.fixture(scope="module")
def chain(tmp_path_factory):
    """Collected files (one of them by two workers) and the tarp-bc pretrain run on them."""
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("doom")
    store = Store(f"sqlite:///{root}/runs.db")
    files = [collect("doom", task, "expert", 2, out_dir=root / "datasets", seed=i, workers=2 if i == 0 else 1,
                     max_steps=STEPS, store=store) for i, task in enumerate(PRETRAIN_TASKS)]
    summary = pretrain_run(PretrainSpec("tarp-bc", data=tuple(str(f) for f in files), overrides=TINY_PRETRAIN,
                                        out=str(root / "ckpt"), workspace=str(root)), store).result
    return root, store, files, summary


def test_datasets_hold_grey_frames_and_discrete_actions(chain):
    _, _, files, _ = chain
    with open_dataset(files[0]) as ds:
        assert ds.num_episodes == 2 and ds.num_steps == 2 * STEPS
        assert ds.attrs["image_shape"] == (64, 64, 1) and ds.attrs["frame_stack"] == 4
        assert dict(ds.attrs["action_space"]) == {"type": "discrete", "n": len(ACTION_NAMES)}
        ep = ds.episode(0)
        assert ep.observations.shape == (STEPS + 1, 64, 64, 1) and ep.actions.dtype == np.int64
    data = OfflineData.load([str(f) for f in files], frame_stack=4)
    info = data.info
    assert info.discrete and info.num_actions == len(ACTION_NAMES) and info.channels == 1
    assert info.tasks == tuple(sorted(PRETRAIN_TASKS)) and info.steps == 3 * 2 * STEPS
    batch = data.sample(8, torch.Generator().manual_seed(0))
    assert batch["obs"].shape == (8, 4, 64, 64) and batch["action"].dtype == torch.int64


def test_tarp_bc_trains_categorical_heads(chain):
    _, store, _, summary = chain
    assert summary["suite"] == "doom" and sorted(summary["tasks"]) == sorted(PRETRAIN_TASKS)
    steps, ce = store.metric_series([summary["run_id"]], "bc/ce")[summary["run_id"]]
    assert len(ce) == TINY_PRETRAIN["steps"] and ce[0] == pytest.approx(np.log(len(ACTION_NAMES)), abs=0.3)
    assert np.mean(ce[-5:]) < ce[0] - 0.5  # cross-entropy falls well below a uniform guess (measured 2.39 -> 0.84)
    expect = {"image_size": 64, "channels": 1, "frame_stack": 4}
    encoder, checkpoint = load_encoder(summary["checkpoint"], expect=expect, env="doom")
    assert checkpoint["spec"]["channels"] == 1 and checkpoint["spec"]["frame_stack"] == 4


@pytest.mark.parametrize("finetune", [False, True])
def test_ppo_transfer_with_the_pretrained_encoder(chain, finetune):
    root, store, _, summary = chain
    run_id = ppo_transfer("doom", "balanced", str(summary["run_id"]), ppo_config("doom", "small", TINY_PPO),
                          seed=0, finetune=finetune, store=store, checkpoint_root=root / "transfer")
    run = store.get_run(run_id)
    assert run.status == "completed" and run.kind == "transfer" and run.method == "tarp-bc"
    assert run.parent_id == summary["run_id"]
    assert run.config["representation"] == ("trained" if finetune else "frozen")
    steps, returns = store.metric_series([run_id], "eval/return")[run_id]
    assert list(steps) == [0, 128, 256] and np.isfinite(returns).all()
    _, losses = store.metric_series([run_id], "ppo/value_loss")[run_id]
    assert len(losses) == 256 // 64 and np.isfinite(losses).all()
    agent = load_weights(checkpoint_folder(root / "transfer", store, run_id) / "agent.pt")
    encoder_keys = [k for k in agent["ppo"] if k.startswith("encoder.")]
    assert bool(encoder_keys) == finetune  # frozen: features were computed once, the encoder is not in the agent
    if finetune:
        pretrained = load_weights(summary["checkpoint"])["encoder"]
        assert not torch.equal(agent["ppo"]["encoder.linear.weight"], pretrained["linear.weight"])


@pytest.mark.slow
def test_cli_collects_with_two_workers(tmp_path):
    done = tarp(tmp_path, "collect", "--env", "doom", "--tasks", "frags", "--workers", "2", "--episodes", "2",
                "--max-steps", str(STEPS), "--json")
    assert done.returncode == 0, done.stderr
    with open_dataset(tmp_path / "datasets" / "doom" / "frags-expert.h5") as ds:
        assert ds.num_episodes == 2 and ds.num_steps == 2 * STEPS
    assert json.loads(done.stdout)


def test_policy_transfer_starts_ppo_from_a_behaviour_cloned_categorical_policy(chain, tmp_path):
    """policy-bc on discrete data is PPO's policy MLP trained by cross-entropy; PPO starts from it (the same
    action probabilities on the first observation) and trains it and its encoder further."""
    from tarp_core.envs.doom import make_env
    from tarp_core.rl.onpolicy import PPOTransfer
    from tarp_core.runs.transfer.representation import resolve_representation

    root, store, files, _ = chain
    config = ppo_config("doom", "small", TINY_PPO)
    with pytest.raises(BadInput, match="no completed policy-bc run in the store fits this PPO actor"):
        ppo_transfer("doom", "balanced", "policy-transfer", config, store=store, checkpoint_root=tmp_path)
    policy = pretrain_run(PretrainSpec("policy-bc", data=tuple(str(f) for f in files), overrides=TINY_PRETRAIN,
                                       out=str(tmp_path / "policy"), workspace=str(tmp_path)), store).result
    assert policy["metrics"]["bc/accuracy"] > policy["metrics"]["bc/accuracy_majority"] - 0.2
    assert store.get_run(policy["run_id"]).config["policy.layers"] == 1  # PPO's one hidden layer
    rep = resolve_representation("policy-transfer", "doom", False, store, config=config)
    assert rep.kind == "trained" and rep.parent_run == policy["run_id"]
    env, eval_env = make_env("balanced", seed=0), make_env("balanced", seed=1)
    try:
        learner = PPOTransfer(rep, env, eval_env, config, seed=0)
        obs, _ = env.reset(seed=5)
        x = torch.from_numpy(obs).unsqueeze(0)
        weights = load_weights(policy["checkpoint"])
        with torch.no_grad():
            pretrained = torch.nn.Sequential(rep.encoder, learner.agent.ppo.policy)(x)
            dist, _ = learner.agent.ppo.heads(x)
        assert weights["policy"]["kind"] == "categorical"
        for name, value in weights["policy"]["actor"].items():
            assert torch.equal(learner.agent.ppo.policy.state_dict()[name], value)
        torch.testing.assert_close(dist.logits, torch.log_softmax(pretrained, -1))
    finally:
        env.close()
        eval_env.close()
    run_id = ppo_transfer("doom", "balanced", "policy-transfer", config, store=store, checkpoint_root=tmp_path)
    run = store.get_run(run_id)
    assert run.status == "completed" and run.method == "policy-transfer" and run.parent_id == policy["run_id"]
    agent = load_weights(checkpoint_folder(tmp_path, store, run_id) / "agent.pt")["ppo"]
    assert not torch.equal(agent["policy.0.weight"], weights["policy"]["actor"]["0.weight"])  # trained further
    assert not torch.equal(agent["encoder.linear.weight"], weights["encoder"]["linear.weight"])


def test_ppo_transfer_refuses_continuous_actions(chain, tmp_path):
    _, store, _, _ = chain
    with pytest.raises(BadInput, match="PPO transfer needs discrete actions"):
        ppo_transfer("dmc", "run", "oracle", ppo_config("dmc", "small", TINY_PPO), store=store,
                     checkpoint_root=tmp_path)
    assert store.list_runs(kind="transfer", suite="dmc") == []  # refused before a run started


def test_cli_transfer_trains_ppo_on_discrete_actions(chain):
    root, _, _, summary = chain
    overrides = [a for k, v in TINY_PPO.items() if k != "steps" for a in ("--set", f"{k}={v}")]
    done = tarp(root, "transfer", "--env", "doom", "--encoder", str(summary["run_id"]), "--steps", "128",
                "--threads", "1", "--json", *overrides)
    assert done.returncode == 0, done.stderr
    [result] = json.loads(done.stdout)
    run = Store(f"sqlite:///{root / 'runs.db'}").get_run(result["run_id"])
    assert run.task == "balanced" and "ppo.clip" in run.config and "sac.hidden" not in run.config
    refused = tarp(root, "transfer", "--env", "doom", "--encoder", "oracle", "--finetune", timeout=120)
    assert refused.returncode == 2 and "--finetune needs an encoder" in refused.stderr


def test_the_oracle_reads_each_state_field_over_its_typical_magnitude(tmp_path):
    """Raw, the state's positions are hundreds of map units beside the angle's sine and cosine (the pilot's
    oracle PPO collapsed on them): the doom oracle records `state: scaled` and reads state / STATE_SCALE, a
    run recorded before the entry (no `state`) keeps its key and reads the state raw."""
    from tarp_core.envs.doom import STATE_SCALE, make_env
    from tarp_core.runs.transfer import TransferSpec, learner_config, recorded_config
    from tarp_core.runs.transfer.representation import resolve_representation
    from tarp_core.store.keys import run_key, with_legacy_values

    spec = TransferSpec("doom", encoder="oracle", overrides=dict(TINY_PPO))
    config = recorded_config(spec, learner_config(spec))
    assert config["state"] == "scaled"
    rep = resolve_representation("oracle", "doom", False, config=config)
    env = make_env("balanced", seed=3, observation="state")
    try:
        _, info = env.reset(seed=3)
        raw = [info["state"]]
        for action in np.random.default_rng(0).integers(env.action_space.n, size=60):
            raw.append(env.step(int(action))[-1]["state"])
    finally:
        env.close()
    raw = np.stack(raw)
    assert np.abs(raw).max() > 100  # health, positions
    scaled = rep.state(raw)
    np.testing.assert_allclose(scaled, raw / np.asarray(STATE_SCALE, np.float32), rtol=1e-6)
    assert np.abs(scaled).max() < 3 and np.abs(scaled).max() > 0.5
    before = {k: v for k, v in config.items() if k != "state"}  # as the pilot's oracle recorded it
    assert resolve_representation("oracle", "doom", False, config=with_legacy_values("transfer", before)).state_scale is None
    key = lambda c: run_key("transfer", None, "doom", "balanced", 0, c)  # noqa: E731
    assert key(before) == key({**before, "state": "raw"}) != key(config)
    dmc = TransferSpec("dmc", encoder="oracle")
    assert "state" not in recorded_config(dmc, learner_config(dmc))  # dm_control's state is of order one
