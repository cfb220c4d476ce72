"""VAE: a beta-VAE on the shared encoder (Higgins et al. 2017), unsupervised.

The encoder's output is the mean of the Gaussian posterior q(z|x) (so the transferred
representation is the posterior mean) and a linear head on it gives the log-variance.
A sample of z is decoded (nets/decoder.py) to the input frame stack, scaled to [-1, 1].

The "beta constraint" of appendix D (vae.beta, 100 on dmc) is read as in the paper's code
family, where beta divides the KL term of a Gaussian likelihood summed over pixels:

    per sample:  sum over pixels (x_hat - x)^2  +  KL(q(z|x) || N(0, I)) / beta

Larger beta therefore means a weaker pull towards the prior (CARLA's 10 regularises more
than dmc's 100). The trainer's loss is this divided by the number of pixel values D, so
that it reads as a per-pixel squared error: `recon_mse + kl / (beta * D)`; Adam is
insensitive to that constant scale. Metrics: vae/recon_mse (per pixel value), vae/kl
(nats per sample) and vae/recon_mse_batch_mean, the error of predicting the batch's mean
image, the trivial baseline the reconstruction must beat.
"""

import torch
from torch import nn

from tarp_core.nets.decoder import ConvDecoder, to_unit_range
from tarp_core.objectives.base import Objective

LOG_VAR_RANGE = (-10.0, 4.0)


def gaussian_kl(mean: torch.Tensor, log_var: torch.Tensor) -> torch.Tensor:
    """KL(N(mean, exp(log_var)) || N(0, I)) summed over the last dimension."""
    return 0.5 * (mean.pow(2) + log_var.exp() - 1.0 - log_var).sum(-1)


def reparameterise(mean: torch.Tensor, log_var: torch.Tensor) -> torch.Tensor:
    return mean + torch.randn_like(mean) * (0.5 * log_var).exp()


class VAE(Objective):
    name = "vae"
    requires = frozenset()
    headline = "vae/recon_mse"

    def __init__(self, config, info, encoder=None):
        super().__init__(config, info, encoder)
        self.beta = float(config.get("vae.beta", 100.0))
        self.log_var = nn.Linear(self.latent, self.latent)
        self.decoder = ConvDecoder(self.latent, info.channels * info.frame_stack, info.image_size)

    def loss(self, batch):
        obs = batch["obs"]
        target = to_unit_range(obs)
        mean = self.encoder(obs)
        log_var = self.log_var(mean).clamp(*LOG_VAR_RANGE)
        recon = self.decoder(reparameterise(mean, log_var))
        mse = (recon - target).pow(2).mean()
        kl = gaussian_kl(mean, log_var).mean()
        pixels = target[0].numel()
        loss = mse + kl / (self.beta * pixels)
        with torch.no_grad():
            baseline = (target - target.mean(0, keepdim=True)).pow(2).mean()
        return loss, {"vae/recon_mse": mse.item(), "vae/kl": kl.item(),
                      "vae/recon_mse_batch_mean": baseline.item()}
