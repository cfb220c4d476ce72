"""The KL weight of vae, pred-o and pred-r+o: learned toward a target KL (the default) or fixed.

The appendix's "beta constraint" (vae 100, 10 on driving; prediction 50, 5 on driving, 10 on
Doom) is, in the paper's code, `target_kl`: the per-dimension mean KL the posterior should
carry. There the loss is

    recon_mse + beta * kl                 (recon_mse per pixel value, kl per latent dimension)

and beta = exp(log_beta) is learned by dual gradient descent with its own optimiser (RAdam,
lr 3e-4, log_beta starting at 0), one step per training batch on

    beta_loss = beta * (target_kl - kl.detach())

so beta grows while the KL is above the target and shrinks while it is below. `mode="learned"`
does this (the default, `<prefix>.beta_mode`), with the dual step's gradient as `<prefix>.beta_update` says:

  "beta" (the paper's code; vae's default): d/d(log_beta) = beta * (target_kl - kl). Adam divides it by
        the root of its running mean square, which remembers the larger gradients of larger betas, so
        while beta falls the steps shrink: measured from log_beta 0 with the KL held at 0 below a target
        50, log_beta is -1.1 after 5,000 steps and -4.4 after 20,000 at lr 3e-4, and even at lr 3e-2 only
        -9.7 and -17.4 (about log(t), whatever the lr). The paper's code trains 100 epochs of 3 cycles
        over its data (its configs), not tarp's 20,000 steps; within these a prediction model's latent
        stays at its prior (KL 0 per dim).
  "log" (pred-o and pred-r+o's default): d/d(log_beta) = target_kl - kl, whose size does not fall with
        beta, so log_beta moves about beta_lr a step in either direction: at lr 1e-3 it can go from 0
        to -20 (beta 2e-9) within 20,000 steps, and steps shrink again as the KL nears its target.

`mode="fixed"` keeps tarp's earlier reading of the same number as a fixed divisor of the KL summed
over dimensions and the squared error summed over pixels: per-pixel `recon_mse + kl_sum / (beta * D)`.

log_beta is a parameter of the objective (saved in its state_dict with the beta optimiser's
state, so a resumed run continues exactly) that the trainer's optimiser never sees: its
requires_grad is off and this module sets its gradient itself.
"""

import math
from dataclasses import dataclass
from typing import Dict

import torch
from torch import nn

from tarp_core.hyperparameters import choice, declare, rate
from tarp_core.objectives.base import ObjectiveArgs

BETA_MODES = ("learned", "fixed")
BETA_UPDATES = ("beta", "log")


@dataclass(frozen=True)
class KLArgs(ObjectiveArgs):
    """The KL weight's hyperparameters, under an objective's PREFIX ("vae.", "pred."). `target_kl` is the
    appendix's beta constraint (also the fixed mode's beta); `beta_update` and `beta_lr` the dual step's
    (see the module docstring; the paper's code: "beta", 3e-4). An objective redeclares the defaults
    that differ."""

    beta_mode: str = declare(choice("learned", BETA_MODES, "learned: beta by dual gradient descent toward "
                                                           "target_kl (the paper's code); fixed: beta as given"))
    target_kl: float = declare(rate(100.0, "beta constraint: target per-dimension mean KL (learned mode)"))
    beta: float = declare(rate(100.0, "fixed mode only: KL summed over z weighted 1/beta against the summed "
                                      "pixel error"))
    beta_update: str = declare(choice("beta", BETA_UPDATES, "learned mode: d/d(log beta) of beta*(target-kl) "
                                                            "(beta) or of log beta*(target-kl) (log)"))
    beta_lr: float = declare(rate(3e-4, "learned mode: RAdam step of log beta"))
    initial_beta: float = declare(rate(1.0))


class KLWeight(nn.Module):
    """The KL term of a loss: `weighted(kl_sum, dims, pixels)` -> (loss term, metrics)."""

    def __init__(self, args: KLArgs):
        """`args`: the objective's KL hyperparameters (its metrics are named by their prefix)."""
        super().__init__()
        self.prefix = args.PREFIX.rstrip(".")
        self.mode, self.update = args.beta_mode, args.beta_update
        self.target_kl = args.target_kl
        self.fixed_beta = args.beta
        initial = args.initial_beta
        self.log_beta = nn.Parameter(torch.tensor(math.log(initial)), requires_grad=False)
        self.beta_optimizer = torch.optim.RAdam([self.log_beta], lr=args.beta_lr,
                                                betas=(0.9, 0.999))

    @property
    def beta(self) -> float:
        return float(self.log_beta.exp())

    def weighted(self, kl_sum: torch.Tensor, dims: int, pixels: int) -> torch.Tensor:
        """The KL term to add to the per-pixel reconstruction error, for `kl_sum` (KL summed over
        `dims` latent dimensions, already averaged over samples). In learned mode, while training,
        beta then takes one dual step toward the target."""
        if self.mode == "fixed":
            return kl_sum / (self.fixed_beta * pixels)
        kl = kl_sum / dims                       # per-dimension mean KL, the reference code's kl
        beta = self.log_beta.detach().exp()
        if self.training:
            self._dual_step(float(kl.detach()))
        return beta * kl

    def _dual_step(self, kl: float) -> None:
        # "beta": d/d(log_beta) of beta * (target_kl - kl), the paper code's; "log": of log_beta * (target_kl - kl).
        scale = self.log_beta.detach().exp() if self.update == "beta" else torch.ones(())
        self.log_beta.grad = (scale * (self.target_kl - kl)).reshape(self.log_beta.shape)
        self.beta_optimizer.step()
        self.log_beta.grad = None

    def metrics(self, kl_sum: float, dims: int) -> Dict[str, float]:
        out = {f"{self.prefix}/kl_per_dim": kl_sum / dims}
        if self.mode == "learned":
            out[f"{self.prefix}/beta"] = self.beta
        return out

    # The beta optimiser's state travels in the objective's state_dict (training checkpoints).
    def get_extra_state(self):
        return {"beta_optimizer": self.beta_optimizer.state_dict()}

    def set_extra_state(self, state) -> None:
        if state and "beta_optimizer" in state:
            self.beta_optimizer.load_state_dict(state["beta_optimizer"])
