"""A frozen encoder whose features come out standardised per dimension, as SAC and PPO take them.

    stats = FeatureStatistics.of(features)                 # features (N, D) of the encoder's own frames
    encoder = StandardisedFeatures(frozen_encoder, stats)  # same input, same latent size

Each dimension is shifted by its mean and divided by its standard deviation over the sample, with a
floor for near-constant dimensions tied to the sample's median standard deviation (`FLOOR` of it):
a tiny epsilon would blow a dimension that barely moves up to the size of the ones that carry the
frame, and an encoder's features may sit at any scale (first walker study: tarp-bisim's std 0.041,
pred-o's rms 6.05). Scaling and shifting the encoder's output changes nothing downstream: the floor
scales with the median.
"""

from dataclasses import dataclass

import torch
from torch import nn

FLOOR = 0.1  # a dimension's std is taken as at least this share of the median std over dimensions


@dataclass(frozen=True)
class FeatureStatistics:
    mean: torch.Tensor    # (D,)
    std: torch.Tensor     # (D,), floored

    @classmethod
    def of(cls, features: torch.Tensor, floor: float = FLOOR) -> "FeatureStatistics":
        features = features.double()
        if features.dim() != 2 or len(features) < 2:
            raise ValueError(f"feature statistics need (N >= 2, D) features, got {tuple(features.shape)}")
        std = features.std(0)
        median = std.median()
        if not torch.isfinite(features).all() or median <= 0:
            raise ValueError("the encoder's features are constant or not finite on its frames: nothing to standardise")
        return cls(features.mean(0).float(), std.clamp_min(floor * median).float())


class StandardisedFeatures(nn.Module):
    """`encoder` (frozen) followed by (features - mean) / std; exposes the encoder's `latent` and `spec`."""

    def __init__(self, encoder: nn.Module, stats: FeatureStatistics):
        super().__init__()
        self.encoder = encoder
        self.latent = encoder.latent
        self.register_buffer("mean", stats.mean.detach().clone())
        self.register_buffer("inverse_std", 1.0 / stats.std.detach().clone())

    @property
    def spec(self):
        return self.encoder.spec

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return (self.encoder(obs) - self.mean) * self.inverse_std
