"""The policy-transfer baseline: policy-bc pretrains one SAC-shaped policy on all tasks; SAC starts from it."""

import pytest
import torch

from tarp_core import config as presets
from tarp_core.config import sac_config
from tarp_core.envs import make
from tarp_core.errors import BadInput
from tarp_core.objectives import make_objective
from tarp_core.objectives.policy_bc import PolicyBC
from tarp_core.objectives.trainer import train
from tarp_core.runs.pretrain import PretrainSpec
from tarp_core.runs.pretrain import run as pretrain_run
from tarp_core.rl.offpolicy import _Agent, _build_sac
from tarp_core.runs.transfer.representation import resolve_representation
from tarp_core.runs.transfer import TransferSpec, ensure_policy
from tarp_core.runs.transfer.learners import train_seeds
from tarp_core.runs.collect import collect
from tarp_core.store import Store

from helpers import Recorder

TINY = {"steps": 200, "sac.initial_steps": 100, "eval_every": 200, "eval_episodes": 1, "sac.hidden": 32,
        "sac.batch_size": 16, "eval_episode_steps": 20}
POLICY = {"steps": 20, "batch_size": 16, "log_every": 10, "checkpoint_every": 0, "threads": 1,
          "policy.hidden": 32, "policy.layers": 2}


def test_policy_bc_beats_the_mean_action_and_saves_its_policy(squares, tmp_path):
    cfg = {"steps": 300, "batch_size": 32, "lr": 1e-3, "log_every": 100, "checkpoint_every": 0, "seed": 0,
           "augment.shift": 0, "latent": 64, "policy.hidden": 64, "policy.layers": 2}
    objective = make_objective("policy-bc", cfg, squares.info)
    result = train(objective, squares, cfg, run=Recorder(), checkpoint_dir=tmp_path)
    metrics = result["metrics"]
    assert metrics["bc/mse"] < 0.5 * metrics["bc/mse_mean_action"], metrics
    ckpt = torch.load(result["checkpoint"], weights_only=True)
    policy = ckpt["policy"]
    assert (policy["hidden"], policy["layers"], policy["action_dim"]) == (64, 2, squares.info.action_dim)
    assert torch.equal(policy["actor"]["linears.0.weight"], objective.actor.net.linears[0].weight)


@pytest.fixture(scope="module")
def dmc_data(tmp_path_factory):
    """Real walker datasets of the three pretrain tasks, as `tarp collect` lays them out."""
    root = tmp_path_factory.mktemp("walker")
    for task in ("stand", "walk", "walk_back"):
        collect("dmc", task, "expert", 1, out_dir=root / "datasets", max_steps=30, distractors="none")
    return root


def test_sac_starts_from_the_pretrained_policy(dmc_data, tmp_path, monkeypatch):
    monkeypatch.chdir(dmc_data)
    store = Store(f"sqlite:///{tmp_path}/runs.db")
    files = [str(dmc_data / "datasets" / "dmc" / f"{t}-expert.h5") for t in ("stand", "walk", "walk_back")]
    policy_run = pretrain_run(PretrainSpec("policy-bc", suite="dmc", data=tuple(files), overrides=POLICY,
                                           out=str(tmp_path / "bc"), workspace=str(tmp_path)), store).run_id
    config = sac_config("dmc", "small", TINY)

    rep = resolve_representation("policy-transfer", "dmc", False, store, config=config)
    assert rep.kind == "trained" and rep.label == "policy-transfer" and rep.parent_run == policy_run
    env = make("dmc", "run", distractors="none")
    agent = _Agent(rep, env.action_space, 24, torch.device("cpu"))
    sac = _build_sac(rep, agent, config, [0, 1], env.observation_space, env.action_space, torch.device("cpu"))
    for m in range(2):  # every seed starts from the whole pretrained policy: actor and encoder
        assert torch.equal(sac.actor.net.linears[-1].weight[m], rep.actor["linears.2.weight"][0])
        assert all(torch.equal(a, b) for a, b in zip(sac.encoders[m].state_dict().values(),
                                                        rep.encoder.state_dict().values()))
    assert sac.train_encoder

    [run_id] = train_seeds("dmc", "run", f"policy-transfer:{policy_run}", config, [0], distractors="none",
                           store=store, checkpoint_root=tmp_path / "ckpt")
    run = store.get_run(run_id)
    assert (run.status, run.method, run.parent_id) == ("completed", "policy-transfer", policy_run)
    assert run.config["finetune"] is True and run.config["representation"] == "trained"


def test_policy_transfer_pretrains_a_policy_when_the_store_has_none(dmc_data, tmp_path, monkeypatch):
    monkeypatch.chdir(dmc_data)
    for key, value in POLICY.items():
        monkeypatch.setitem(presets.PRETRAIN_COMMON if key in presets.PRETRAIN_COMMON
                            else PolicyBC.defaults, key, value)
    store = Store(f"sqlite:///{tmp_path}/runs.db")
    config = sac_config("dmc", "small", TINY)
    unresolved = resolve_representation("policy-transfer", "dmc", False, store, config=config)
    assert unresolved.encoder is None and store.list_runs() == []
    with pytest.raises(BadInput, match="no completed policy-bc run in the store fits this SAC actor"):
        train_seeds("dmc", "run", "policy-transfer", config, [0], distractors="none", store=store,
                    checkpoint_root=tmp_path / "ckpt")
    spec = TransferSpec("dmc", "policy-transfer", overrides=TINY, workspace=dmc_data)
    made = ensure_policy(spec, config, store)  # the run layer pretrains it, on the workspace's datasets
    rep = resolve_representation("policy-transfer", "dmc", False, store, config=config)
    [run] = store.list_runs(kind="pretrain")
    assert (run.method, run.status, rep.parent_run, made) == ("policy-bc", "completed", run.id, run.id)
    assert run.config["policy.hidden"] == 32  # sized to fit this SAC actor
    assert run.checkpoint_path.startswith(str(dmc_data / "checkpoints"))
    # A second look-up reuses it; an actor of another width does not fit it and names the fix.
    assert ensure_policy(spec, config, store) == run.id
    wide = sac_config("dmc", "small", dict(TINY, **{"sac.hidden": 64}))
    with pytest.raises(BadInput, match="--set policy.hidden=64"):
        resolve_representation(f"policy-transfer:{run.id}", "dmc", False, store, config=wide)


def test_policy_transfer_refuses_a_run_that_is_not_a_policy(dmc_data, tmp_path):
    store = Store(f"sqlite:///{tmp_path}/runs.db")
    files = [str(dmc_data / "datasets" / "dmc" / "walk-expert.h5")]
    bc = pretrain_run(PretrainSpec("tarp-bc", suite="dmc", data=tuple(files), overrides={"steps": 2, "batch_size": 8,
                                   "threads": 1}, out=str(tmp_path / "bc"), workspace=str(tmp_path)), store).run_id
    config = sac_config("dmc", "small", TINY)
    with pytest.raises(BadInput, match=f"run {bc} is a pretrain run of tarp-bc, not a policy-bc pretrain run"):
        resolve_representation(f"policy-transfer:{bc}", "dmc", False, store, config=config)
    with pytest.raises(BadInput, match="expected policy-transfer:<run id"):
        resolve_representation("policy-transfer:abc", "dmc", False, store, config=config)
