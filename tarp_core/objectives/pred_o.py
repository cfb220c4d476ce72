"""Pred-O: stochastic video prediction in the style of SVG-LP (Denton & Fergus 2018), unsupervised.

From a step t the sampler gives the frame stacks x_0..x_h of steps t..t+h (h = pred.horizon,
6 on dmc). The shared encoder embeds each stack, e_i = phi(x_i). For i = 1..h:

    posterior   q(z_i | x_<=i)      an LSTM over e_1..e_h with a Gaussian head
    prior       p(z_i | x_<i)       an LSTM over e_0..e_{h-1} with a Gaussian head (learned prior)
    predictor   g_i = LSTM([e_{i-1}, z_i])   (z_i drawn from the posterior while training)
    decoder     [g_i, e_{i-1}] -> the newest frame of x_i (its older frames are already in x_{i-1})

The decoder also sees e_{i-1}, SVG's skip from the last observed frame (here the latent
vector rather than conv maps, so all content still passes through the shared encoder's
output); without it the LSTM path alone learns little more than the mean frame in short runs.

Training is teacher-forced, so each LSTM runs once over the whole sequence. Steps past
the end of an episode are masked out. The KL weight has vae.py's two modes, `pred.beta_mode`:
"learned" (the default, the paper's code) reads the appendix's beta constraint as
`pred.target_kl` (50 on dmc, 5 on driving, 10 on Doom), the per-dimension mean KL(q || p) over
the valid steps, with the loss `recon_mse + beta * kl_per_dim` and beta learned by dual gradient
descent toward the target (logged as pred/beta); "fixed" is tarp's earlier reading, per
predicted frame `recon_mse + kl / (pred.beta * D)` with the KL summed over z and D the pixel
count. The shared encoder (on full frame stacks, as downstream RL feeds it) is the one transferred.

Metrics: pred/recon_mse (per pixel value), pred/kl (nats per step), pred/kl_per_dim,
pred/beta (learned mode) and pred/recon_mse_copy_last, the error of predicting each frame as
a copy of the previous one, the trivial baseline.
"""

from typing import Dict, NamedTuple, Tuple

import torch
from torch import nn
from torch.nn import functional as F

from tarp_core.nets.decoder import ConvDecoder
from tarp_core.nets.encoder import to_unit_range
from tarp_core.objectives.base import Objective
from tarp_core.objectives.kl_constraint import KLWeight, kl_defaults
from tarp_core.objectives.vae import LOG_VAR_RANGE, reparameterise


def gaussian_kl_between(mean_q, log_var_q, mean_p, log_var_p) -> torch.Tensor:
    """KL(N(mean_q, var_q) || N(mean_p, var_p)) of diagonal Gaussians, summed over the last dimension."""
    return 0.5 * (log_var_p - log_var_q + (log_var_q.exp() + (mean_q - mean_p).pow(2)) / log_var_p.exp()
                  - 1.0).sum(-1)


class GaussianLSTM(nn.Module):
    """An LSTM over a sequence `(B, T, in)` with a diagonal Gaussian `(mean, log_var)` per step."""

    def __init__(self, in_dim: int, hidden: int, out_dim: int):
        super().__init__()
        self.lstm = nn.LSTM(in_dim, hidden, batch_first=True)
        self.head = nn.Linear(hidden, 2 * out_dim)

    def forward(self, x: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        h, _ = self.lstm(x)
        mean, log_var = self.head(h).chunk(2, -1)
        return mean, log_var.clamp(*LOG_VAR_RANGE)


class Rollout(NamedTuple):
    """One teacher-forced pass over a batch of sequences (h = horizon)."""

    recon: torch.Tensor    # (B, h, C, H, W) predicted newest frames of x_1..x_h, [-1, 1] scale
    target: torch.Tensor   # (B, h, C, H, W) the true ones
    previous: torch.Tensor # (B, h, C, H, W) the newest frames of x_0..x_{h-1} (the copy-last baseline)
    kl: torch.Tensor       # (B, h) KL(posterior || prior) per step
    state: torch.Tensor    # (B, h, hidden) predictor outputs g_1..g_h
    mask: torch.Tensor     # (B, h) 1 where frame i exists in the episode


class PredO(Objective):
    name = "pred-o"
    requires = frozenset()
    image_keys = ()        # frames of a sequence must stay aligned: no random shift
    headline = "pred/recon_mse"
    defaults = {
        **kl_defaults("pred", 50.0),    # beta constraint 50 (dmc), as vae's
        "pred.horizon": 6,              # predicted future frames (dmc)
        "pred.z": 32,                   # stochastic latent per step (SVG-LP)
        "pred.rnn_hidden": 256,         # posterior, prior and predictor LSTMs
        "augment.shift": 0,
    }
    suite_defaults = {
        "driving": {"pred.target_kl": 5.0, "pred.beta": 5.0, "pred.horizon": 8},
        "doom": {"pred.target_kl": 10.0, "pred.beta": 10.0},
    }

    def __init__(self, config, info, encoder=None):
        super().__init__(config, info, encoder)
        config = self.config
        self.horizon = int(config["pred.horizon"])
        self.kl_weight = KLWeight(config, "pred")
        z_dim = self.z_dim = int(config["pred.z"])
        self.rnn_hidden = int(config["pred.rnn_hidden"])
        self.posterior = GaussianLSTM(self.latent, self.rnn_hidden, z_dim)
        self.prior = GaussianLSTM(self.latent, self.rnn_hidden, z_dim)
        self.predictor = nn.LSTM(self.latent + z_dim, self.rnn_hidden, batch_first=True)
        self.decoder = ConvDecoder(self.rnn_hidden + self.latent, info.channels, info.image_size)

    @property
    def sample_kwargs(self):
        return {"horizon": self.horizon}

    def rollout(self, batch: Dict[str, torch.Tensor]) -> Rollout:
        seq = batch["obs_seq"]                                    # (B, h+1, stack*C, H, W) uint8
        b, steps = seq.shape[:2]
        x = to_unit_range(seq.flatten(0, 1))                      # converted once, channels-last float
        e = self.encoder.encode_unit(x).view(b, steps, -1)        # (B, h+1, latent)
        mean_q, log_var_q = self.posterior(e[:, 1:])
        mean_p, log_var_p = self.prior(e[:, :-1])
        z = reparameterise(mean_q, log_var_q)
        g, _ = self.predictor(torch.cat([e[:, :-1], z], -1))      # (B, h, hidden)
        recon = self.decoder(torch.cat([g, e[:, :-1]], -1).flatten(0, 1))
        recon = recon.view(b, steps - 1, *recon.shape[1:])
        newest = x.unflatten(0, (b, steps))[:, :, -self.info.channels:]  # views of the encoder's input
        kl = gaussian_kl_between(mean_q, log_var_q, mean_p, log_var_p)
        return Rollout(recon, newest[:, 1:], newest[:, :-1], kl, g, batch["mask_seq"])

    @staticmethod
    def masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        return (x * mask).sum() / mask.sum().clamp(min=1)

    @staticmethod
    def frame_mse(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """Per-pixel squared error of (B, h, C, H, W) frames, per step: (B, h)."""
        return F.mse_loss(a, b, reduction="none").mean((2, 3, 4))

    def video_loss(self, out: Rollout, batch) -> Tuple[torch.Tensor, Dict[str, float]]:
        mse = self.masked_mean(self.frame_mse(out.recon, out.target), out.mask)  # per pixel
        kl = self.masked_mean(out.kl, out.mask)                                 # per step
        loss = mse + self.kl_weight.weighted(kl, dims=self.z_dim, pixels=out.target[0, 0].numel())
        with torch.no_grad():
            copy_last = self.masked_mean(self.frame_mse(out.previous, out.target), out.mask)
        return loss, {"pred/recon_mse": mse.item(), "pred/kl": kl.item(),
                      "pred/recon_mse_copy_last": copy_last.item(), **self.kl_weight.metrics(kl.item(), self.z_dim)}

    def loss(self, batch):
        return self.video_loss(self.rollout(batch), batch)
