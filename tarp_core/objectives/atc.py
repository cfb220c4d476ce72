"""ATC: augmented temporal contrast (Stooke et al. 2021), unsupervised.

The anchor is observation t, the positive observation t+k (k = atc.temporal_shift, 3),
both randomly shifted. The online encoder, a linear projection and a residual MLP
predictor embed the anchor; momentum copies (tau = atc.target_tau) of the encoder and
projection embed the positive. Logits are bilinear, anchor W target^T, and InfoNCE
treats the other positives of the batch as negatives. The online encoder is transferred.
"""

import copy
from dataclasses import dataclass
from typing import ClassVar

import torch
import torch.nn.functional as F
from torch import nn

from tarp_core.nets.mlp import mlp
from tarp_core.hyperparameters import count, declare, fraction, probability, whole
from tarp_core.objectives.base import Objective, ObjectiveArgs, augment_shift

PREDICTOR_HIDDEN = 512  # ATC's anchor MLP


class ResidualPredictor(nn.Module):
    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.mlp = mlp(dim, hidden, dim, layers=1)

    def forward(self, x):
        return x + self.mlp(x)


@dataclass(frozen=True)
class ATCArgs(ObjectiveArgs):
    """atc's keys (appendix D)."""

    PREFIX: ClassVar[str] = "atc."
    augment_shift: int = augment_shift(4, "random-shift padding in pixels of anchor and positive")
    temporal_shift: int = declare(whole(3, "the positive is the frame this many steps later (appendix D)"))
    shift_probability: float = declare(probability(1.0, "the share of samples randomly shifted"))
    target_tau: float = declare(fraction(0.01, "Polyak rate of the momentum target encoder"))
    projection: int = declare(count(128, "the contrastive projection's size"))


class ATC(Objective):
    name = "atc"
    requires = frozenset()
    image_keys = ("obs", "positive_obs")
    headline = "atc/accuracy"
    Args = ATCArgs

    def __init__(self, config, info, encoder=None):
        super().__init__(config, info, encoder)
        dim = self.args.projection
        self.temporal_shift = self.args.temporal_shift
        self.tau = self.args.target_tau
        self.projection = nn.Linear(self.latent, dim)
        self.predictor = ResidualPredictor(dim, PREDICTOR_HIDDEN)
        self.bilinear = nn.Linear(dim, dim, bias=False)
        self.target_encoder = copy.deepcopy(self.encoder).requires_grad_(False)
        self.target_projection = copy.deepcopy(self.projection).requires_grad_(False)

    @property
    def sample_kwargs(self):
        return {"positive_offset": self.temporal_shift}

    @property
    def augmentation(self):
        return self.common.augment_shift, self.args.shift_probability

    def loss(self, batch):
        anchor = self.predictor(self.projection(self.encoder(batch["obs"])))
        with torch.no_grad():
            positive = self.target_projection(self.target_encoder(batch["positive_obs"]))
        logits = anchor @ self.bilinear(positive).t()          # (B, B): anchor W positive^T
        logits = logits - logits.max(1, keepdim=True).values.detach()
        labels = torch.arange(len(logits), device=logits.device)
        loss = F.cross_entropy(logits, labels)
        accuracy = (logits.argmax(1) == labels).float().mean()
        return loss, {"atc/loss": loss.item(), "atc/accuracy": accuracy.item()}

    @torch.no_grad()
    def after_step(self):
        for online, target in ((self.encoder, self.target_encoder), (self.projection, self.target_projection)):
            for p, tp in zip(online.parameters(), target.parameters()):
                tp.lerp_(p, self.tau)
