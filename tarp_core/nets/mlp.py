"""Multi-layer perceptrons for heads, projections and predictors."""

from torch import nn


def mlp(in_dim: int, hidden: int, out_dim: int, layers: int = 1, activation=nn.ReLU) -> nn.Sequential:
    """`layers` hidden layers of width `hidden` with `activation`, then a linear output layer.

    layers=0 gives a single linear map from in_dim to out_dim.
    """
    modules = []
    width = in_dim
    for _ in range(layers):
        modules += [nn.Linear(width, hidden), activation()]
        width = hidden
    modules.append(nn.Linear(width, out_dim))
    return nn.Sequential(*modules)
