"""VAE: a beta-VAE on the shared encoder (Higgins et al. 2017), unsupervised.

The encoder's output is the mean of the Gaussian posterior q(z|x) (so the transferred
representation is the posterior mean) and a linear head on it gives the log-variance.
A sample of z is decoded (nets/decoder.py) to the input frame stack, scaled to [-1, 1].

The KL weight (kl_constraint.py) has two modes, `vae.beta_mode`:

- "learned" (the default, the paper's code): the appendix's beta constraint is `vae.target_kl`
  (100 on dmc, 10 on driving), the per-dimension mean KL the posterior should carry; the loss is
  `recon_mse + beta * kl_per_dim` with beta learned by dual gradient descent toward that target
  (its own RAdam optimiser, `vae.beta_lr`, starting at `vae.initial_beta`), logged as vae/beta.
- "fixed": tarp's earlier reading, `vae.beta` as a fixed divisor of the KL summed over the latent
  against the squared error summed over pixels, i.e. per pixel `recon_mse + kl / (vae.beta * D)`.

Metrics: vae/recon_mse (per pixel value), vae/kl (nats per sample), vae/kl_per_dim, vae/beta
(learned mode) and vae/recon_mse_batch_mean, the error of predicting the batch's mean image,
the trivial baseline the reconstruction must beat.
"""

import torch
from dataclasses import dataclass
from typing import ClassVar

from torch import nn
from torch.nn import functional as F

from tarp_core.nets.decoder import ConvDecoder, pixel_mse
from tarp_core.nets.encoder import to_unit_range
from tarp_core.objectives.base import Objective
from tarp_core.objectives.kl_constraint import KLArgs, KLWeight

LOG_VAR_RANGE = (-10.0, 4.0)


def gaussian_kl(mean: torch.Tensor, log_var: torch.Tensor) -> torch.Tensor:
    """KL(N(mean, exp(log_var)) || N(0, I)) summed over the last dimension."""
    return 0.5 * (mean.pow(2) + log_var.exp() - 1.0 - log_var).sum(-1)


def reparameterise(mean: torch.Tensor, log_var: torch.Tensor) -> torch.Tensor:
    return mean + torch.randn_like(mean) * (0.5 * log_var).exp()


@dataclass(frozen=True)
class VAEArgs(KLArgs):
    """vae's keys: the KL weight's (beta constraint 100 on dmc, 10 on driving)."""

    PREFIX: ClassVar[str] = "vae."


class VAE(Objective):
    name = "vae"
    requires = frozenset()
    headline = "vae/recon_mse"
    Args = VAEArgs
    suite_defaults = {"driving": {"vae.target_kl": 10.0, "vae.beta": 10.0}}

    def __init__(self, config, info, encoder=None):
        super().__init__(config, info, encoder)
        self.kl_weight = KLWeight(self.args)
        self.log_var = nn.Linear(self.latent, self.latent)
        self.decoder = ConvDecoder(self.latent, info.channels * info.frame_stack, info.image_size)

    def loss(self, batch):
        target = to_unit_range(batch["obs"])  # converted once: the encoder's input and the decoder's target
        mean = self.encoder.encode_unit(target)
        log_var = self.log_var(mean).clamp(*LOG_VAR_RANGE)
        recon = self.decoder(reparameterise(mean, log_var))
        mse = pixel_mse(recon, target)  # one fused kernel each way (a pow, a mean and their backward: 2.3x slower)
        kl = gaussian_kl(mean, log_var).mean()
        loss = mse + self.kl_weight.weighted(kl, dims=self.latent, pixels=target[0].numel())
        with torch.no_grad():  # the squared error of the batch's mean image
            # as a (B, pixels) matrix (a view of the channels-last batch): a reduction over the batch
            # axis of the 4-d channels-last tensor is 2.6x slower, `var` 6.5x (docs/results.md)
            flat = target.permute(0, 2, 3, 1).reshape(len(target), -1)
            baseline = F.mse_loss(flat, flat.mean(0, keepdim=True).expand_as(flat))
        return loss, {"vae/recon_mse": mse.item(), "vae/kl": kl.item(),
                      "vae/recon_mse_batch_mean": baseline.item(), **self.kl_weight.metrics(kl.item(), self.latent)}
