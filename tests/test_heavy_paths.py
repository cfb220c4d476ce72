"""The fast heavy paths compute what the plain formulas compute, and the allocator policy holds.

The reconstruction and prediction objectives convert each batch once (channels-last), decode
channels-last and take fused squared errors (issue 32): their losses, metrics and every gradient
must equal those of the objectives' formulas written plainly (NCHW float targets, pow and mean),
on the same weights and batch, to float tolerance.
"""

import os
import subprocess
import sys

import pytest
import torch

from tarp_core.objectives import pretrain_config
from tarp_core.objectives import OBJECTIVES, make_objective
from tarp_core.objectives.vae import gaussian_kl
from tarp_core.objectives.pred_o import gaussian_kl_between


def plain_unit(frames):
    return frames.float() / 127.5 - 1.0


def plain_decode(decoder, x):
    h = torch.nn.functional.leaky_relu(decoder.linear(x)).view(-1, decoder.top, 4, 4).contiguous()
    for layer in decoder.deconvs:
        h = layer(h.contiguous())
    return h


def plain_vae_loss(obj, batch):
    obs = batch["obs"]
    target = plain_unit(obs)
    mean = obj.encoder(obs.contiguous())
    log_var = obj.log_var(mean).clamp(-10.0, 4.0)
    recon = plain_decode(obj.decoder, mean + torch.randn_like(mean) * (0.5 * log_var).exp())
    mse = (recon - target).pow(2).mean()
    kl = gaussian_kl(mean, log_var).mean()
    baseline = (target - target.mean(0, keepdim=True)).pow(2).mean()
    return mse + obj.kl_weight.log_beta.detach().exp() * kl / obj.latent, {
        "vae/recon_mse": mse.item(), "vae/kl": kl.item(), "vae/recon_mse_batch_mean": baseline.item()}


def plain_pred_loss(obj, batch):
    seq, mask = batch["obs_seq"], batch["mask_seq"]
    b, steps = seq.shape[:2]
    e = obj.encoder(seq.flatten(0, 1).contiguous()).view(b, steps, -1)
    mean_q, log_var_q = obj.posterior(e[:, 1:])
    mean_p, log_var_p = obj.prior(e[:, :-1])
    z = mean_q + torch.randn_like(mean_q) * (0.5 * log_var_q).exp()
    g, _ = obj.predictor(torch.cat([e[:, :-1], z], -1))
    recon = plain_decode(obj.decoder, torch.cat([g, e[:, :-1]], -1).flatten(0, 1)).view(b, steps - 1, 3, 32, 32)
    target = plain_unit(seq[:, 1:, -3:])
    previous = plain_unit(seq[:, :-1, -3:])

    def masked(x):
        return (x * mask).sum() / mask.sum().clamp(min=1)

    mse = masked((recon - target).pow(2).flatten(2).mean(-1))
    kl = masked(gaussian_kl_between(mean_q, log_var_q, mean_p, log_var_p))
    copy_last = masked((previous - target).pow(2).flatten(2).mean(-1))
    loss = mse + obj.kl_weight.log_beta.detach().exp() * kl / obj.z_dim
    metrics = {"pred/recon_mse": mse.item(), "pred/kl": kl.item(), "pred/recon_mse_copy_last": copy_last.item()}
    if obj.name == "pred-r+o":
        reward_mse = masked((obj.predict_rewards(g, batch["task"]) - batch["reward_seq"]).pow(2))
        loss = loss + obj.reward_weight * reward_mse
        metrics["pred/reward_mse"] = reward_mse.item()
    return loss, metrics


PLAIN = {"vae": plain_vae_loss, "pred-o": plain_pred_loss, "pred-r+o": plain_pred_loss}


def _grads(obj, loss):
    obj.zero_grad(set_to_none=True)
    loss.backward()
    return {n: p.grad.clone() for n, p in obj.named_parameters() if p.grad is not None}


@pytest.mark.parametrize("method", sorted(PLAIN))
def test_fast_objective_equals_its_plain_formula(method, squares):
    # pred's plain formula is the teacher-forced rollout with a latent skip (pred.rollout's earlier default)
    pred = {"pred.horizon": 3, "pred.rollout": "teacher-forced", "pred.skips": "latent"}
    config = pretrain_config(method, "dmc", {"batch_size": 16, **({} if method == "vae" else pred)})
    torch.manual_seed(0)
    obj = make_objective(method, config, squares.info)
    obj.kl_weight.eval()  # no dual step of beta between the two evaluations
    batch = squares.sample(16, torch.Generator().manual_seed(1), **obj.sample_kwargs)

    torch.manual_seed(5)
    loss, metrics = obj.loss(batch)
    fast = _grads(obj, loss)
    torch.manual_seed(5)  # the same reparameterisation noise
    plain_loss, plain_metrics = PLAIN[method](obj, batch)
    plain = _grads(obj, plain_loss)

    assert loss.item() == pytest.approx(plain_loss.item(), rel=1e-5)
    for key, value in plain_metrics.items():
        assert metrics[key] == pytest.approx(value, rel=1e-4, abs=1e-7), key
    assert fast.keys() == plain.keys() and len(fast) > 10
    for name, grad in plain.items():
        torch.testing.assert_close(fast[name], grad, rtol=1e-4, atol=1e-6, msg=name)


def test_decoder_output_is_channels_last_and_the_encoder_takes_it_back(squares):
    obj = make_objective("vae", pretrain_config("vae", "dmc"), squares.info)
    frames = squares.sample(4, torch.Generator().manual_seed(0))["obs"]
    unit = obj.encoder.encode_unit  # frames already in [-1, 1] give what the uint8 frames give
    from tarp_core.nets.encoder import to_unit_range

    x = to_unit_range(frames)
    assert x.is_contiguous(memory_format=torch.channels_last) and x.min() >= -1 and x.max() <= 1
    torch.testing.assert_close(unit(x), obj.encoder(frames))
    assert obj.decoder(torch.zeros(2, obj.latent)).is_contiguous(memory_format=torch.channels_last)


def _rss_after_free(policy: str) -> int:
    """Resident bytes a fresh process keeps after allocating and freeing 256 MB, under `policy`."""
    code = ("import torch, resource\n"
            "from tarp_core.memory import keep_freed_memory\n"
            "print(keep_freed_memory())\n"
            "def rss(): return int(open('/proc/self/statm').read().split()[1]) * resource.getpagesize()\n"
            "before = rss(); x = torch.ones(64 * 2**20); del x\n"
            "print(rss() - before)\n")
    env = dict(os.environ, TARP_MALLOC=policy)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    applied, kept = out.stdout.split()
    assert applied == str(policy != "system")
    return int(kept)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's allocator policy")
def test_keep_freed_memory_keeps_a_freed_block_for_reuse_and_system_opts_out():
    assert _rss_after_free("keep") > 200 * 2**20   # freed, but kept by the process for the next step
    assert _rss_after_free("system") < 32 * 2**20  # glibc's default: unmapped at once
