"""ATC: augmented temporal contrast (Stooke et al. 2021), unsupervised.

The anchor is observation t, the positive observation t+k (k = atc.temporal_shift, 3),
both randomly shifted. The online encoder, a linear projection and a residual MLP
predictor embed the anchor; momentum copies (tau = atc.target_tau) of the encoder and
projection embed the positive. Logits are bilinear, anchor W target^T, and InfoNCE
treats the other positives of the batch as negatives. The online encoder is transferred.
"""

import copy

import torch
import torch.nn.functional as F
from torch import nn

from tarp_core.nets.mlp import mlp
from tarp_core.objectives.base import Objective

PREDICTOR_HIDDEN = 512  # ATC's anchor MLP


class ResidualPredictor(nn.Module):
    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.mlp = mlp(dim, hidden, dim, layers=1)

    def forward(self, x):
        return x + self.mlp(x)


class ATC(Objective):
    name = "atc"
    requires = frozenset()
    image_keys = ("obs", "positive_obs")
    headline = "atc/accuracy"
    defaults = {
        "atc.temporal_shift": 3,        # positive = frame t+3 (appendix D)
        "atc.shift_probability": 1.0,   # random shift always applied
        "atc.target_tau": 0.01,         # momentum target encoder update
        "atc.projection": 128,
        "augment.shift": 4,
    }

    def __init__(self, config, info, encoder=None):
        super().__init__(config, info, encoder)
        config = self.config
        dim = int(config["atc.projection"])
        self.temporal_shift = int(config["atc.temporal_shift"])
        self.tau = float(config["atc.target_tau"])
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
        return int(self.config["augment.shift"]), float(self.config["atc.shift_probability"])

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
