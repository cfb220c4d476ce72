"""Batched MLPs: M independent networks evaluated with one batched matmul per layer (SAC, CQL heads).

SAC's twin critics are one BatchedMLP with 2 members, and several agents trained in
lockstep (e.g. one expert per task) share each layer's `baddbmm`, so the tiny
networks of state-based SAC pay Python's per-op overhead once, not M times.
"""

import math

import torch
from torch import nn


class BatchedLinear(nn.Module):
    def __init__(self, members: int, in_features: int, out_features: int):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(members, in_features, out_features))
        self.bias = nn.Parameter(torch.empty(members, 1, out_features))
        nn.init.uniform_(self.weight, -self.bound, self.bound)
        nn.init.uniform_(self.bias, -self.bound, self.bound)

    @property
    def bound(self) -> float:
        return 1.0 / math.sqrt(self.weight.shape[1])  # nn.Linear's default initialisation, per member

    @torch.no_grad()
    def reset_member(self, m: int) -> None:
        """Redraw member m's weights from torch's global RNG (weight, then bias)."""
        self.weight[m].uniform_(-self.bound, self.bound)
        self.bias[m].uniform_(-self.bound, self.bound)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (M, B, in) -> (M, B, out)
        return torch.baddbmm(self.bias, x, self.weight)


class BatchedMLP(nn.Module):
    """`layers` hidden layers of width `hidden` with ReLU, then a linear output, for each member."""

    def __init__(self, members: int, in_features: int, hidden: int, out_features: int, layers: int = 2):
        super().__init__()
        sizes = [in_features] + [hidden] * layers + [out_features]
        self.members = members
        self.linears = nn.ModuleList(BatchedLinear(members, a, b) for a, b in zip(sizes[:-1], sizes[1:]))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for i, linear in enumerate(self.linears):
            x = linear(x)
            if i < len(self.linears) - 1:
                x = torch.relu(x)
        return x

    def reset_member(self, m: int) -> None:
        """Redraw member m's weights, layer by layer, from torch's global RNG."""
        for linear in self.linears:
            linear.reset_member(m)

    def matmul_flops(self, batch: int, first_layer_only: bool = False) -> int:
        """Multiply-add FLOPs of one forward pass of all members at this batch size (or of its first layer)."""
        linears = self.linears[:1] if first_layer_only else self.linears
        return sum(2 * batch * self.members * l.weight.shape[1] * l.weight.shape[2] for l in linears)

    def member_state_dict(self, m: int) -> dict:
        """The weights of member m alone, as a 1-member BatchedMLP's state dict."""
        return {k: v[m:m + 1].detach().cpu().clone() for k, v in self.state_dict().items()}
