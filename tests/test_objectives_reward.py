"""The reward- and policy-based objectives (tarp-v, tarp-v+bc, tarp-cql) on small real datasets.

The square datasets of test_offline_data: a bright square moves over noise, the action is
the square's position and the reward its x position (negated for walk_back), so returns
and actions can be learnt from the stacked frames.
"""

import math

import pytest
import torch

from tarp_core.data.offline import OfflineData
from tarp_core.encoders import load_encoder
from tarp_core.errors import BadInput
from tarp_core.objectives import make_objective, usable_methods
from tarp_core.objectives.trainer import train
from tarp_core.runs.pretrain import PretrainSpec
from tarp_core.runs.pretrain import run as pretrain_run
from tarp_core.runs.transfer.representation import resolve_representation
from tarp_core.store import Store

from helpers import SMALL, Recorder, write_squares, one_thread  # noqa: F401

GAMMA = 0.4


@pytest.fixture(autouse=True)
def _one_thread(one_thread):
    yield


def config(**overrides):
    cfg = {"steps": 150, "batch_size": 32, "lr": 1e-3, "log_every": 50, "checkpoint_every": 0, "seed": 0,
           "augment.shift": 0, "hidden": 64, "latent": 64, "threads": 1, "value.gamma": GAMMA}
    cfg.update(overrides)
    return cfg


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return tmp_path_factory.mktemp("squares")


@pytest.fixture(scope="module")
def rewarded(folder):
    files = [write_squares(folder / f"{task}-expert.h5", task, episodes=6, steps=30, seed=i, size=SMALL)
             for i, task in enumerate(("walk", "walk_back"))]
    return OfflineData.load(files, gamma=GAMMA)


def test_tarp_v_value_error_falls_below_the_return_variance(rewarded, tmp_path):
    cfg = config()
    objective = make_objective("tarp-v", cfg, rewarded.info)
    assert len(objective.heads) == 2 and objective.data_gamma(cfg) == GAMMA
    run = Recorder()
    metrics = train(objective, rewarded, cfg, run=run, checkpoint_dir=tmp_path)["metrics"]
    assert metrics["value/mse"] < 0.1 * metrics["value/return_var"], metrics
    assert run.logs[0][1]["value/mse"] > metrics["value/mse"]
    # Without returns in the batches (data loaded without gamma) the objective says how to load it.
    no_returns = OfflineData.load(rewarded.info.files)
    with pytest.raises(ValueError, match="gamma=0.4"):
        objective.loss(no_returns.sample(4, torch.Generator()))


def test_tarp_v_bc_trains_value_heads_on_rewards_and_bc_heads_on_demonstrations(folder, tmp_path):
    files = [write_squares(folder / "walk-rewards.h5", "walk", episodes=6, steps=30, seed=3, size=SMALL),
             write_squares(folder / "walk_back-demos.h5", "walk_back", episodes=6, steps=30, seed=4,
                           rewards=False, size=SMALL)]
    data = OfflineData.load(files, gamma=GAMMA)
    cfg = config(steps=200)
    objective = make_objective("tarp-v+bc", cfg, data.info)
    assert len(objective.value.heads) == 1 and len(objective.bc.heads) == 1
    assert objective.value.encoder is objective.encoder is objective.bc.encoder
    metrics = train(objective, data, cfg, checkpoint_dir=tmp_path)["metrics"]
    assert metrics["value/mse"] < 0.1 * metrics["value/return_var"], metrics
    assert metrics["bc/mse"] < 0.1 * metrics["bc/mse_mean_action"], metrics
    assert 0.3 < metrics["v+bc/value_fraction"] < 0.7


def test_tarp_cql_losses_are_finite_and_fall(rewarded, tmp_path):
    cfg = config(steps=200, **{"cql.alpha": 3.0, "cql.action_samples": 1})
    objective = make_objective("tarp-cql", cfg, rewarded.info)
    assert objective.sample_kwargs == {"next_obs": True}
    run = Recorder()
    train(objective, rewarded, cfg, run=run, checkpoint_dir=tmp_path)
    first, last = run.logs[0][1], run.logs[-1][1]
    assert all(math.isfinite(v) for _, logged in run.logs for v in logged.values())
    assert set(last) >= {"cql/critic_loss", "cql/cql_term", "cql/actor_loss", "cql/alpha"}
    assert last["cql/critic_loss"] < 0.5 * first["cql/critic_loss"], (first, last)
    assert last["cql/cql_term"] < first["cql/cql_term"] and last["loss"] < first["loss"], (first, last)
    assert last["cql/alpha"] < 1.0  # entropy above the target -|A|: the temperature is tuned down
    # The target critics trail the online ones.
    online, target = objective.critics.latent_in.weight, objective.target_critics.latent_in.weight
    assert not torch.equal(online, target) and not target.requires_grad


def test_tarp_cql_actor_gradient_reaches_actions_but_not_the_critics(rewarded):
    objective = make_objective("tarp-cql", config(), rewarded.info)
    z = torch.randn(5, 64)
    actions = torch.rand(5, 2, 2, requires_grad=True)
    q = objective._fixed_critics(z, actions, torch.tensor([0, 1, 1, 0, 1]))
    assert q.shape == (2, 5, 2)
    q.sum().backward()
    assert actions.grad is not None and actions.grad.abs().sum() > 0
    assert all(p.grad is None for p in objective.critics.parameters())


@pytest.mark.parametrize("method", ["tarp-v", "tarp-v+bc", "tarp-cql"])
def test_checkpoint_loads_for_transfer(method, folder, tmp_path):
    """pretrain() loads returns with the method's gamma, records the config, and the encoder transfers."""
    path = folder / "walk-64.h5"
    if not path.exists():
        write_squares(path, "walk", episodes=2, steps=8, seed=5)
    store = Store(f"sqlite:///{tmp_path / 'runs.db'}")
    overrides = {"steps": 3, "batch_size": 8, "log_every": 1, "checkpoint_every": 0, "threads": 1}
    result = pretrain_run(PretrainSpec(method, data=(str(path),), overrides=overrides, out=str(tmp_path / "ckpt"),
                                       workspace=str(tmp_path)), store).result
    assert result["steps"] == 3 and all(math.isfinite(v) for v in result["metrics"].values())
    config = store.get_run(result["run_id"]).config
    assert config["cql.alpha" if method == "tarp-cql" else "value.gamma"] == (3.0 if method == "tarp-cql" else 0.4)
    encoder, ckpt = load_encoder(result["checkpoint"])
    assert ckpt["method"] == method and encoder.spec["image_size"] == 64 and encoder.frame_stack == 3
    rep = resolve_representation(result["checkpoint"], "dmc", finetune=False)
    assert rep.kind == "frozen" and rep.label == method


def test_demonstration_only_data_is_refused_naming_the_file_and_the_usable_methods(tmp_path):
    path = write_squares(tmp_path / "stand-demos.h5", "stand", episodes=1, steps=4, rewards=False, size=SMALL)
    data = OfflineData.load([path], gamma=GAMMA)
    usable = usable_methods(data.info)
    assert "tarp-bc" in usable and not {"tarp-v", "tarp-v+bc", "tarp-cql"} & set(usable)
    for method, needs in (("tarp-v", "needs rewards"), ("tarp-cql", "needs rewards"),
                          ("tarp-v+bc", "needs rewards in at least one dataset")):
        with pytest.raises(BadInput) as err:
            make_objective(method, config(), data.info)
        assert str(err.value) == (f"{method} {needs} but {path} holds demonstrations only; "
                                  f"methods that can use it: {', '.join(usable)}")
    store = Store(f"sqlite:///{tmp_path / 'runs.db'}")
    with pytest.raises(BadInput, match=f"tarp-v needs rewards but {path}"):
        pretrain_run(PretrainSpec("tarp-v", data=(path,), out=str(tmp_path / "ckpt"), workspace=str(tmp_path)), store)
    assert store.list_runs() == []  # refused before a run starts
