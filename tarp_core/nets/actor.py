"""The SAC policy network: a tanh-squashed Gaussian over actions in [-1, 1], for M members.

Downstream SAC acts with it; the policy-bc objective pretrains one (encoder plus this
head) for the policy-transfer baseline, so the two must stay the same module.
"""

import torch
from torch import nn

from tarp_core.nets.batched import BatchedMLP
from tarp_core.nets.distributions import tanh_gaussian

LOG_STD_MIN, LOG_STD_MAX = -10.0, 2.0


class SquashedGaussianActor(nn.Module):
    def __init__(self, members: int, feature_dim: int, action_dim: int, hidden: int, layers: int):
        super().__init__()
        self.net = BatchedMLP(members, feature_dim, hidden, 2 * action_dim, layers)

    def distribution(self, features: torch.Tensor):
        """(mean, log_std) of the pre-tanh Gaussian for features (M, B, D)."""
        mean, log_std = self.net(features).chunk(2, dim=-1)
        return mean, LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (torch.tanh(log_std) + 1)

    @staticmethod
    def sample(mean: torch.Tensor, log_std: torch.Tensor, noise=None):
        """(action, log_prob) from standard normal `noise`; tanh(mean) and None when noise is None."""
        if noise is None:
            return torch.tanh(mean), None
        return tanh_gaussian(mean, log_std, noise)

    def forward(self, features: torch.Tensor, deterministic: bool = False):
        """(action, log_prob) for features (M, B, D); log_prob is None when deterministic."""
        mean, log_std = self.distribution(features)
        return self.sample(mean, log_std, None if deterministic else torch.randn_like(mean))
