"""TARP-Bisim: multi-task deep bisimulation (DBC, Zhang et al. 2021; paper section 4).

Per task i an embedding head z^i = h^i(phi(x)), an MLP as in the paper's equation and code (whose
heads have no normalisation), so the bisimulation loss sees the encoder's scale;
`bisim.head_norm` True ends each head in a LayerNorm (DBC's encoder output; tarp's earlier heads),
which divides out any scale of phi(x) and leaves the encoder free to shrink it,
a Gaussian latent transition model P^i(z' | z, a) (mean and sigma, sigma squashed into
[bisim.min_sigma, bisim.max_sigma]) and a reward head r^i(.) on the predicted next mean.
Momentum copies (tau = bisim.target_tau) of the encoder and the embedding heads give z_bar.

Each sample is paired with a random sample of the same task; with the 2-Wasserstein
distance of diagonal Gaussians in closed form, W2 = sqrt(|mu_j - mu_k|^2 + |sigma_j - sigma_k|^2),

    bisim      = (|z_j - z_k|_1 - |r_j - r_k| - gamma * W2(P(z_bar_j, a_j), P(z_bar_k, a_k)))^2
    transition = Gaussian NLL of z_bar(next obs) under P(z, a)   (per latent dimension)
    reward     = (r(mean of P(z, a)) - r)^2

with the W2 term computed without gradients (DBC). The loss is
transition + bisim.reward_weight * reward + bisim.weight * bisim (1 and 0.1 on dmc,
appendix D). Metrics: bisim/bisim_loss, bisim/reward_loss, bisim/transition_loss and
bisim/reward_mse_mean (the error of predicting the batch's mean reward). The online
encoder is transferred.
"""

import copy
from dataclasses import dataclass
from typing import ClassVar

import torch
import torch.nn.functional as F
from torch import nn

from tarp_core import hyperparameters as hp  # a module name: the field `weight` would hide hp.weight
from tarp_core.nets.mlp import mlp
from tarp_core.objectives.base import Objective, ObjectiveArgs


def own_task(modules: nn.ModuleList, x: torch.Tensor, task: torch.Tensor) -> torch.Tensor:
    """Each sample's output from its own task's module: (B, ...)."""
    outputs = torch.stack([m(x) for m in modules], 1)   # (B, tasks, ...)
    return outputs[torch.arange(len(task), device=task.device), task]


def same_task_pairs(task: torch.Tensor):
    """Two index vectors (j, k) pairing every sample with a random sample of the same task."""
    # Sorting by task plus a random fraction groups the tasks in a random order within each group;
    # two such orders line the groups up, so position n of both holds samples of one task.
    orders = [torch.argsort(task.double() * 2 + torch.rand(len(task), dtype=torch.float64).to(task.device)) for _ in range(2)]
    return orders[0], orders[1]


class GaussianTransition(nn.Module):
    """P(z' | z, a): a diagonal Gaussian; returns (mean, sigma)."""

    def __init__(self, embedding: int, action_dim: int, hidden: int, min_sigma: float, max_sigma: float):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(embedding + action_dim, hidden), nn.LayerNorm(hidden), nn.ReLU(),
                                 nn.Linear(hidden, 2 * embedding))
        self.min_sigma, self.max_sigma = min_sigma, max_sigma

    def forward(self, za: torch.Tensor) -> torch.Tensor:
        mean, raw = self.net(za).chunk(2, -1)
        sigma = self.min_sigma + (self.max_sigma - self.min_sigma) * torch.sigmoid(raw)
        return torch.stack([mean, sigma], 1)  # (B, 2, E): stacked so own_task can pick per sample


@dataclass(frozen=True)
class TarpBisimArgs(ObjectiveArgs):
    """tarp-bisim's keys (DBC's heads; the bisimulation weight 0.1 on dmc, 0.01 on driving, 10 on doom)."""

    PREFIX: ClassVar[str] = "bisim."
    weight: float = hp.declare(hp.weight(0.1, "bisimulation loss weight (dmc)"))
    reward_weight: float = hp.declare(hp.weight(1.0, "reward prediction loss weight"))
    gamma: float = hp.declare(hp.fraction(0.99, "discount of the bisimulation metric"))
    embedding: int = hp.declare(hp.count(50, "per-task embedding size (DBC)"))
    target_tau: float = hp.declare(hp.fraction(0.05, "Polyak rate of the momentum target encoder and heads"))
    min_sigma: float = hp.declare(hp.rate(1e-4, "the transition model's sigma range (DBC)"))
    max_sigma: float = hp.declare(hp.rate(10.0))
    head_norm: bool = hp.declare(hp.flag(False, "True: heads end in a LayerNorm (tarp's earlier heads; hides phi's scale)"))


class TarpBisim(Objective):
    name = "tarp-bisim"
    requires = frozenset({"rewards"})
    image_keys = ("obs", "next_obs")
    headline = "bisim/bisim_loss"
    Args = TarpBisimArgs
    suite_defaults = {"driving": {"bisim.weight": 0.01}, "doom": {"bisim.weight": 10.0}}

    def __init__(self, config, info, encoder=None):
        super().__init__(config, info, encoder)
        args = self.args
        embedding, hidden = args.embedding, self.common.hidden
        self.gamma, self.bisim_weight, self.reward_weight = args.gamma, args.weight, args.reward_weight
        self.tau = args.target_tau
        sigmas = args.min_sigma, args.max_sigma
        self.action_in = info.num_actions if info.discrete else info.action_dim
        tasks = range(info.num_tasks)
        norm = args.head_norm
        self.heads = nn.ModuleList(nn.Sequential(mlp(self.latent, hidden, embedding),
                                                 *([nn.LayerNorm(embedding)] if norm else []))
                                   for _ in tasks)
        self.transitions = nn.ModuleList(GaussianTransition(embedding, self.action_in, hidden, *sigmas)
                                         for _ in tasks)
        self.reward_heads = nn.ModuleList(mlp(embedding, hidden, 1) for _ in tasks)
        self.target_encoder = copy.deepcopy(self.encoder).requires_grad_(False)
        self.target_heads = copy.deepcopy(self.heads).requires_grad_(False)

    @property
    def sample_kwargs(self):
        return {"next_obs": True}

    def _action(self, action: torch.Tensor) -> torch.Tensor:
        if self.info.discrete:
            return F.one_hot(action, self.action_in).float()
        return action.float()

    def loss(self, batch):
        task, reward = batch["task"], batch["reward"]
        action = self._action(batch["action"])
        b = len(task)
        z = own_task(self.heads, self.encoder(batch["obs"]), task)
        mean, sigma = own_task(self.transitions, torch.cat([z, action], -1), task).unbind(1)
        with torch.no_grad():
            z_bar = own_task(self.target_heads, self.target_encoder(torch.cat([batch["obs"], batch["next_obs"]])),
                             task.repeat(2))
            z_bar, next_bar = z_bar[:b], z_bar[b:]
            mean_bar, sigma_bar = own_task(self.transitions, torch.cat([z_bar, action], -1), task).unbind(1)

        transition = (0.5 * ((mean - next_bar) / sigma).pow(2) + sigma.log()).mean()
        predicted = own_task(self.reward_heads, mean, task).squeeze(-1)
        reward_loss = F.mse_loss(predicted, reward)

        j, k = same_task_pairs(task)
        z_dist = (z[j] - z[k]).abs().sum(-1)
        w2 = ((mean_bar[j] - mean_bar[k]).pow(2).sum(-1) + (sigma_bar[j] - sigma_bar[k]).pow(2).sum(-1)).sqrt()
        target = (reward[j] - reward[k]).abs() + self.gamma * w2
        bisim = (z_dist - target).pow(2).mean()

        loss = transition + self.reward_weight * reward_loss + self.bisim_weight * bisim
        metrics = {"bisim/bisim_loss": bisim.item(), "bisim/reward_loss": reward_loss.item(),
                   "bisim/transition_loss": transition.item(),
                   "bisim/reward_mse_mean": (reward - reward.mean()).pow(2).mean().item()}
        return loss, metrics

    @torch.no_grad()
    def after_step(self):
        for online, target in ((self.encoder, self.target_encoder), (self.heads, self.target_heads)):
            for p, tp in zip(online.parameters(), target.parameters()):
                tp.lerp_(p, self.tau)
