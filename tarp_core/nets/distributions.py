"""The tanh-squashed Gaussian of SAC-style policies (used by downstream SAC and by tarp-cql)."""

import math

import torch
from torch.nn import functional as F

_HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)


def tanh_gaussian(mean: torch.Tensor, log_std: torch.Tensor, noise: torch.Tensor):
    """A reparameterised sample tanh(mean + std * noise) in [-1, 1] and its log-density, summed over
    the last axis (the Gaussian's, minus the tanh Jacobian in its numerically stable softplus form).
    `mean` and `log_std` broadcast against `noise`."""
    pre_tanh = mean + noise * log_std.exp()
    log_prob = (-0.5 * noise.pow(2) - log_std - _HALF_LOG_2PI).sum(-1)
    log_prob = log_prob - (2 * (math.log(2) - pre_tanh - F.softplus(-2 * pre_tanh))).sum(-1)
    return torch.tanh(pre_tanh), log_prob
