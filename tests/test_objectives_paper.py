"""The objectives as the paper trains them (issue 33 item 3), each beside the earlier variant a config
value keeps: tarp-cql's critics with an encoder of their own, tarp-bisim's heads without LayerNorm,
pred-o's KL weight reaching its target within the budget and its open-loop rollout from a context;
and the run keys of the runs made before (an old value pinned gives the key the run recorded).

Tiny square datasets (tests/conftest.py `squares`) keep each test to seconds.
"""

import json
import math
import sqlite3
from contextlib import closing
from pathlib import Path

import pytest
import torch
from torch import nn

from tarp_core.objectives import pretrain_config
from tarp_core.encoders import load_encoder
from tarp_core.errors import BadInput
from tarp_core.objectives import make_objective
from tarp_core.objectives.kl_constraint import KLWeight
from tarp_core.objectives.pred_o import PredOArgs
from tarp_core.objectives.trainer import train
from tarp_core.store.keys import run_key

from helpers import SMALL, one_thread  # noqa: F401

STUDY = Path(__file__).resolve().parents[1] / "docs" / "studies" / "walker-study.db"
TINY = {"batch_size": 16, "lr": 1e-3, "hidden": 32, "latent": 32, "threads": 1, "augment.shift": 0,
        "log_every": 1, "checkpoint_every": 0, "seed": 0}
# What a recipe of the first walker study pins to train as it did: the new entries at their legacy
# values, and pred's beta_lr, an existing key whose default changed (3e-4 -> 1e-3).
OLD_PRED = {"pred.rollout": "teacher-forced", "pred.skips": "latent", "pred.context": 1,
            "pred.beta_update": "beta", "pred.beta_lr": 3e-4}
OLD = {"tarp-cql": {"cql.critic_encoder": "shared"}, "tarp-bisim": {"bisim.head_norm": True},
       "pred-o": OLD_PRED, "pred-r+o": OLD_PRED, "vae": {"vae.beta_update": "beta"}}
NEW_ENTRIES = {"cql.critic_encoder", "bisim.head_norm", "pred.rollout", "pred.skips", "pred.context",
               "pred.beta_update", "vae.beta_update"}
DATA = ["collect:0123abcd"]  # the datasets' identities: any, the same on both sides


@pytest.fixture(autouse=True)
def _one_thread(one_thread):
    yield


def pretrain_key(method, config, suite="dmc"):
    return run_key("pretrain", method, suite, None, 0, config, DATA)


# ---- keys -------------------------------------------------------------------------------------------

@pytest.mark.parametrize("method", sorted(OLD))
def test_old_values_pinned_give_the_key_of_a_config_recorded_without_the_new_entries(method):
    pinned = pretrain_config(method, "dmc", OLD[method])
    recorded = {k: v for k, v in pinned.items() if k not in NEW_ENTRIES}  # as a run made before recorded it
    assert recorded != pinned
    assert pretrain_key(method, pinned) == pretrain_key(method, recorded)
    default = pretrain_config(method, "dmc")
    if method == "vae":  # vae's dual step stays the paper code's: its default is the legacy value
        assert pretrain_key(method, default) == pretrain_key(method, recorded)
    else:
        assert pretrain_key(method, default) != pretrain_key(method, recorded)


@pytest.mark.parametrize("run_id", [8, 9, 89, 90, 102])  # tarp-cql, tarp-bisim, vae, pred-o, pred-r+o
def test_the_first_studys_recorded_runs_keep_their_keys_under_the_old_values(run_id):
    with closing(sqlite3.connect(f"file:{STUDY}?mode=ro", uri=True)) as db:
        method, suite, recorded = db.execute("SELECT method, suite, config FROM runs WHERE id = ?",
                                             (run_id,)).fetchone()
    recorded = json.loads(recorded)
    assert not NEW_ENTRIES & set(recorded)
    budget = {"steps": recorded["steps"]}  # the recipe's budget (pred-o's was 5,000)
    pinned = pretrain_config(method, suite, {**OLD[method], **budget})
    assert pretrain_key(method, pinned, suite) == pretrain_key(method, recorded, suite)
    if method != "vae":
        assert pretrain_key(method, pretrain_config(method, suite, budget), suite) != \
            pretrain_key(method, recorded, suite)


# ---- tarp-cql -----------------------------------------------------------------------------------------

def touched(module: nn.Module) -> bool:
    return any(p.grad is not None and bool(p.grad.abs().sum() > 0) for p in module.parameters())


def cql(data, mode):
    torch.manual_seed(0)
    cfg = pretrain_config("tarp-cql", "dmc", {**TINY, "cql.critic_encoder": mode})
    objective = make_objective("tarp-cql", cfg, data.info)
    batch = data.sample(16, torch.Generator().manual_seed(0), **objective.sample_kwargs)
    return objective, objective.losses(batch)


def test_tarp_cql_trains_the_transferred_encoder_by_the_actor_loss_alone(squares):
    objective, (critic_loss, actor_loss, _, _) = cql(squares, "own")
    critic_loss.backward(retain_graph=True)
    assert touched(objective.critic_encoder) and touched(objective.critics)
    assert not touched(objective.encoder) and not touched(objective.policy)
    objective.zero_grad(set_to_none=True)
    actor_loss.backward()
    assert touched(objective.encoder) and touched(objective.policy)
    # the actor's Q values reach neither the critics' encoder nor their heads (SAC)
    assert not touched(objective.critic_encoder) and not touched(objective.critics)


def test_tarp_cql_shared_encoder_is_trained_by_the_critic_loss_as_before(squares):
    objective, (critic_loss, _, _, _) = cql(squares, "shared")
    assert not hasattr(objective, "critic_encoder")
    critic_loss.backward()
    assert touched(objective.encoder) and touched(objective.critics)
    with pytest.raises(BadInput, match="unknown cql.critic_encoder 'both'"):
        cql(squares, "both")


def test_tarp_cql_checkpoint_carries_the_policys_encoder(squares, tmp_path):
    cfg = pretrain_config("tarp-cql", "dmc", {**TINY, "steps": 3})
    objective = make_objective("tarp-cql", cfg, squares.info)
    start = objective.target_critic_encoder.linear.weight.clone()
    result = train(objective, squares, cfg, checkpoint_dir=tmp_path)
    encoder, _ = load_encoder(result["checkpoint"], expect={"image_size": SMALL})
    assert torch.equal(encoder.linear.weight, objective.encoder.linear.weight)
    assert not torch.equal(encoder.linear.weight, objective.critic_encoder.linear.weight)
    # the target critics read frames through a Polyak copy of the critics' encoder
    target = objective.target_critic_encoder.linear.weight
    assert not torch.equal(target, start) and not torch.equal(target, objective.critic_encoder.linear.weight)


# ---- tarp-bisim ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("head_norm", [False, True])
def test_bisim_loss_sees_the_encoders_scale_unless_the_heads_end_in_a_layer_norm(squares, head_norm):
    torch.manual_seed(0)
    cfg = pretrain_config("tarp-bisim", "dmc", {**TINY, "bisim.head_norm": head_norm, "bisim.embedding": 16})
    objective = make_objective("tarp-bisim", cfg, squares.info)
    assert any(isinstance(m, nn.LayerNorm) for m in objective.heads.modules()) == head_norm
    # Heads without biases are positively homogeneous, so only a normalisation can undo a scale of phi.
    with torch.no_grad():
        for m in [*objective.heads.modules(), *objective.target_heads.modules()]:
            if isinstance(m, nn.Linear):
                m.bias.zero_()
    batch = squares.sample(16, torch.Generator().manual_seed(0), **objective.sample_kwargs)

    def bisim_loss(scale):
        with torch.no_grad():  # phi and its momentum copy `scale` times larger
            for encoder in (objective.encoder, objective.target_encoder):
                encoder.linear.weight.mul_(scale)
                encoder.linear.bias.mul_(scale)
        torch.manual_seed(1)  # the same pairs
        return objective.loss(batch)[1]["bisim/bisim_loss"]

    # From a scale at which LayerNorm's eps is negligible (phi as initialised gives head outputs of
    # variance about 3e-5 beside eps 1e-5, where even the LayerNorm passes some of a scale), 4x larger:
    before, after = bisim_loss(100.0), bisim_loss(4.0)
    if head_norm:
        assert after == pytest.approx(before, rel=1e-3)
    else:
        assert abs(after - before) > 0.5 * before, (before, after)


# ---- the KL weight of pred-o and pred-r+o -------------------------------------------------------------

def settle(config, steps=20000):
    """Dual steps against a KL that answers beta: 0 nats per dim down to beta 1, then rising 50/12 per
    unit of -log beta, so the target 50 needs log beta = -12 (beta 6e-6). Returns the KL per step."""
    weight = KLWeight(PredOArgs.of(config))
    kls = []
    for _ in range(steps):
        kl = min(100.0, max(0.0, -float(weight.log_beta) * 50 / 12))
        weight.weighted(torch.tensor(kl), dims=1, pixels=1)
        kls.append(kl)
    return kls


def test_pred_kl_weight_reaches_a_far_target_within_the_budget_and_stays():
    default = pretrain_config("pred-o", "dmc")
    assert default["pred.target_kl"] == 50.0 and default["steps"] == 20000
    kls = settle(default)
    reached = next(i for i, kl in enumerate(kls) if kl >= 0.95 * 50)
    assert reached < 15000, reached
    assert all(abs(kl - 50) < 5 for kl in kls[-2000:]), (min(kls[-2000:]), max(kls[-2000:]))
    # the paper code's step on beta (tarp's earlier default) moves log beta about log(t): never near
    old = settle(pretrain_config("pred-o", "dmc", {"pred.beta_update": "beta", "pred.beta_lr": 3e-4}))
    assert max(old) < 25, max(old)


# ---- open-loop prediction -----------------------------------------------------------------------------

PRED = {**TINY, "pred.horizon": 3, "pred.rnn_hidden": 32, "pred.z": 8}


@pytest.mark.parametrize("method, rollout, context, skips", [
    ("pred-o", "open-loop", 1, "conv"), ("pred-r+o", "open-loop", 2, "conv"), ("pred-o", "open-loop", 1, "latent"),
    ("pred-o", "teacher-forced", 1, "conv"), ("pred-o", "teacher-forced", 1, "latent")])
def test_open_loop_predictions_never_see_the_frames_after_the_context(squares, method, rollout, context, skips):
    torch.manual_seed(0)
    cfg = pretrain_config(method, "dmc", {**PRED, "pred.rollout": rollout, "pred.context": context,
                                          "pred.skips": skips})
    objective = make_objective(method, cfg, squares.info)
    batch = squares.sample(8, torch.Generator().manual_seed(0), **objective.sample_kwargs)
    assert batch["obs_seq"].shape[1] == context + 3
    z = torch.randn(8, 8) if rollout == "open-loop" else torch.randn(8, 3, 8)  # the latent held fixed
    after = dict(batch, obs_seq=batch["obs_seq"].clone())
    after["obs_seq"][:, context:] = 255 - after["obs_seq"][:, context:]  # every stack after the context
    a, b = objective.rollout(batch, z), objective.rollout(after, z)
    assert a.recon.shape == a.target.shape == (8, 3, 3, SMALL, SMALL) and a.mask.shape == (8, 3)
    assert not torch.equal(a.target, b.target)
    if rollout == "open-loop":
        assert torch.equal(a.recon, b.recon) and torch.equal(a.state, b.state)
        before = dict(batch, obs_seq=batch["obs_seq"].clone())
        before["obs_seq"][:, :context] = 255 - before["obs_seq"][:, :context]
        assert not torch.allclose(objective.rollout(before, z).recon, a.recon)  # the context is what it reads
    else:  # teacher-forced: step i reads the true frame i-1
        assert torch.allclose(a.recon[:, 0], b.recon[:, 0]) and not torch.allclose(a.recon[:, 1:], b.recon[:, 1:])
    loss, metrics = objective.loss(batch)
    assert math.isfinite(loss.item()) and metrics["pred/kl"] >= 0


def test_pred_context_needs_an_open_loop_rollout(squares):
    cfg = pretrain_config("pred-o", "dmc", {**PRED, "pred.rollout": "teacher-forced", "pred.context": 2})
    with pytest.raises(BadInput, match="pred.context"):
        make_objective("pred-o", cfg, squares.info)
