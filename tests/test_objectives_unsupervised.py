"""vae, pred-o, pred-r+o and tarp-bisim trained by the shared trainer on small real datasets.

32x32 square datasets (tests/test_offline_data.py) keep the learning tests fast; the
checkpoint test uses 64x64 frames, the dmc suite's size, so that `tarp transfer`'s
loader accepts them.
"""

import math

import numpy as np
import pytest
import torch

from tarp_core.data.offline import OfflineData
from tarp_core.encoders import load_encoder
from tarp_core.errors import BadInput
from tarp_core.nets.decoder import ConvDecoder
from tarp_core.objectives import make_objective
from tarp_core.objectives.tarp_bisim import same_task_pairs
from tarp_core.objectives.trainer import train
from tarp_core.runs.transfer.representation import resolve_representation

from helpers import SMALL, Recorder, write_squares

torch.set_num_threads(1)  # the machine is shared; the trainer also runs on one thread (config "threads")

PRED = {"pred.horizon": 2, "pred.rnn_hidden": 64, "pred.z": 8}


def config(**overrides):
    cfg = {"steps": 300, "batch_size": 16, "lr": 1e-3, "log_every": 50, "checkpoint_every": 0,
           "seed": 0, "augment.shift": 0, "hidden": 64, "latent": 64, "threads": 1}
    cfg.update(overrides)
    return cfg


def run(method, data, cfg, folder):
    objective = make_objective(method, cfg, data.info)
    recorder = Recorder()
    result = train(objective, data, cfg, run=recorder, checkpoint_dir=folder)
    return objective, recorder, result["metrics"]


def test_decoder_mirrors_the_encoder_sizes():
    for size in (32, 64, 128):
        out = ConvDecoder(16, 3, image_size=size)(torch.zeros(2, 16))
        assert out.shape == (2, 3, size, size)


def test_vae_reconstruction_falls_well_below_the_mean_image(squares, tmp_path):
    # beta starts low: at the preset's 1.0 and step 3e-4 it takes thousands of steps to let the KL grow
    cfg = config(steps=400, lr=2e-3, log_every=100, **{"vae.initial_beta": 0.01})
    _, recorder, metrics = run("vae", squares, cfg, tmp_path)
    assert metrics["vae/recon_mse"] < 0.5 * recorder.first("vae/recon_mse"), recorder.logs
    assert metrics["vae/recon_mse"] < 0.6 * metrics["vae/recon_mse_batch_mean"], metrics
    assert metrics["vae/kl"] > 0 and math.isfinite(metrics["loss"])


@pytest.mark.parametrize("target", [0.1, 1.0])
def test_vae_learned_beta_settles_the_kl_at_its_target(squares, tmp_path, target):
    """The paper's code reads the appendix's beta constraint as a target per-dimension KL and learns
    beta by dual gradient descent toward it: on tiny data the KL settles near whichever target is set."""
    cfg = config(steps=400, lr=2e-3, log_every=50, **{"vae.target_kl": target, "vae.beta_lr": 0.05,
                                                      "vae.initial_beta": 0.01})
    objective, recorder, metrics = run("vae", squares, cfg, tmp_path)
    settled = [logged["vae/kl_per_dim"] for _, logged in recorder.logs[-3:]]
    assert all(abs(kl - target) < 0.25 * target for kl in settled), recorder.logs
    assert metrics["vae/kl"] == pytest.approx(metrics["vae/kl_per_dim"] * cfg["latent"], rel=1e-5)
    assert metrics["vae/beta"] == pytest.approx(objective.kl_weight.beta, rel=0.1)  # averaged over 50 steps
    # log beta is the objective's (saved with its optimiser state) but never the trainer's to update.
    state = objective.state_dict()
    assert "kl_weight.log_beta" in state and state["kl_weight._extra_state"]["beta_optimizer"]["state"]
    again = make_objective("vae", cfg, squares.info)
    again.load_state_dict(state)
    assert again.kl_weight.beta == objective.kl_weight.beta
    assert again.kl_weight.beta_optimizer.state_dict()["state"][0]["step"] == 400
    assert not objective.kl_weight.log_beta.requires_grad


def test_kl_weight_modes():
    from tarp_core.objectives.kl_constraint import KLWeight
    from tarp_core.objectives.pred_o import PredOArgs
    from tarp_core.objectives.vae import VAEArgs

    fixed = KLWeight(VAEArgs.of({"vae.beta_mode": "fixed", "vae.beta": 100.0}))
    kl_sum = torch.tensor(64.0, requires_grad=True)
    assert float(fixed.weighted(kl_sum, dims=64, pixels=3072).detach()) == pytest.approx(64.0 / (100.0 * 3072))
    assert "vae/beta" not in fixed.metrics(64.0, 64)

    learned = KLWeight(PredOArgs.of({"pred.target_kl": 0.5, "pred.beta_lr": 0.1, "pred.beta_update": "beta"}))
    term = learned.weighted(kl_sum, dims=64, pixels=3072)     # kl per dim 1.0, above the target
    assert float(term.detach()) == pytest.approx(1.0)         # beta 1 (before its step) * 1.0
    term.backward()
    assert float(kl_sum.grad) == pytest.approx(1 / 64)        # the loss pulls the KL down with weight beta
    assert learned.beta > 1.0                                 # and beta grows while the KL is above the target
    learned.weighted(torch.tensor(0.0), dims=64, pixels=3072)
    learned.weighted(torch.tensor(0.0), dims=64, pixels=3072)
    learned.eval()
    before = learned.beta
    learned.weighted(torch.tensor(0.0), dims=64, pixels=3072)
    assert learned.beta == before                             # no dual step outside training
    with pytest.raises(BadInput, match="unknown vae.beta_mode 'sometimes'"):
        VAEArgs.of({"vae.beta_mode": "sometimes"})


def test_pred_o_predicts_frames_better_than_copying_the_last(squares, tmp_path):
    cfg = config(steps=250, batch_size=8, lr=2e-3, **PRED)
    objective, recorder, metrics = run("pred-o", squares, cfg, tmp_path)
    assert objective.sample_kwargs == {"horizon": 2}
    assert metrics["pred/recon_mse"] < 0.5 * recorder.first("pred/recon_mse"), recorder.logs
    assert metrics["pred/recon_mse"] < 0.6 * metrics["pred/recon_mse_copy_last"], metrics
    assert metrics["pred/kl"] >= 0


def test_pred_r_plus_o_learns_rewards_and_refuses_demonstrations(squares, tmp_path):
    cfg = config(steps=120, batch_size=8, lr=2e-3, log_every=40, **PRED)
    _, recorder, metrics = run("pred-r+o", squares, cfg, tmp_path / "ckpt")
    assert metrics["pred/reward_mse"] < 0.3 * recorder.first("pred/reward_mse"), recorder.logs
    assert metrics["pred/reward_mse"] < 0.1 * metrics["pred/reward_mse_mean"], metrics
    assert "pred/recon_mse" in metrics

    demos = OfflineData.load([write_squares(tmp_path / "walk-demos.h5", "walk", episodes=1, steps=4,
                                            rewards=False, size=SMALL)])
    with pytest.raises(BadInput, match="pred-r\\+o needs rewards"):
        make_objective("pred-r+o", cfg, demos.info)
    make_objective("pred-o", cfg, demos.info)  # the unsupervised one trains on demonstrations


def test_tarp_bisim_losses_are_finite_and_fall(squares, tmp_path):
    cfg = config(steps=300, lr=3e-4, **{"bisim.embedding": 16})
    objective = make_objective("tarp-bisim", cfg, squares.info)
    assert objective.sample_kwargs == {"next_obs": True} and len(objective.heads) == 2
    before = objective.target_encoder.linear.weight.clone()
    recorder = Recorder()
    metrics = train(objective, squares, cfg, run=recorder, checkpoint_dir=tmp_path)["metrics"]
    for _, logged in recorder.logs:
        assert all(math.isfinite(v) for v in logged.values()), logged
    for key in ("bisim/bisim_loss", "bisim/reward_loss", "bisim/transition_loss"):
        assert metrics[key] < recorder.first(key) - 0.1 * abs(recorder.first(key)), (key, recorder.logs)
    assert metrics["bisim/reward_loss"] < 0.3 * metrics["bisim/reward_mse_mean"], metrics
    target = objective.target_encoder.linear.weight
    assert not torch.equal(target, before) and not torch.equal(target, objective.encoder.linear.weight)


def test_same_task_pairs_never_cross_tasks():
    task = torch.tensor([0, 2, 1, 0, 2, 2, 1, 0, 0])
    j, k = same_task_pairs(task)
    assert torch.equal(task[j], task[k])
    assert sorted(j.tolist()) == sorted(k.tolist()) == list(range(len(task)))


@pytest.mark.parametrize("method", ["vae", "pred-o", "pred-r+o", "tarp-bisim"])
def test_checkpoint_loads_for_transfer(method, tmp_path_factory):
    folder = tmp_path_factory.mktemp(method.replace("+", "_"))
    data = OfflineData.load([write_squares(folder / "walk-expert.h5", "walk", episodes=1, steps=6, size=64)])
    cfg = config(steps=2, batch_size=4, log_every=1, latent=256, **PRED)
    objective, _, metrics = run(method, data, cfg, folder / "ckpt")
    assert np.isfinite(metrics["loss"])
    path = str(folder / "ckpt" / "encoder.pt")
    encoder, ckpt = load_encoder(path)
    assert ckpt["method"] == method
    assert torch.equal(encoder.linear.weight, objective.encoder.linear.weight)
    rep = resolve_representation(path, "dmc", finetune=False)
    assert rep.kind == "frozen" and rep.label == method and rep.encoder.latent == 256
