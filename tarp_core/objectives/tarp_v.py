"""TARP-V: per-task value heads regress the data's discounted return (paper section 4).

Each task has an MLP head (`hidden` units) on the shared latent, trained by the squared
error to the return-to-go G_t = sum_t' gamma^(t'-t) r_t' of the data-collection policy
(gamma = value.gamma, 0.4 in every suite). The returns are computed per episode when
the dataset is loaded: `data_gamma(config)` tells the run layer (tarp_core.runs.pretrain) which gamma
to load with.

The trivial baseline, `value/return_var`, is the error of predicting each task's mean
return: the within-task variance of the batch's targets.
"""

from dataclasses import dataclass
from typing import ClassVar

import torch
from torch import nn

from tarp_core.hyperparameters import declare, fraction
from tarp_core.nets.mlp import mlp
from tarp_core.objectives.base import Objective, ObjectiveArgs


def within_task_variance(values: torch.Tensor, task: torch.Tensor, num_tasks: int) -> torch.Tensor:
    """Mean squared deviation of each value from the batch mean of its own task."""
    counts = torch.bincount(task, minlength=num_tasks).clamp(min=1).to(values.dtype)
    means = torch.zeros(num_tasks, dtype=values.dtype).index_add_(0, task, values) / counts
    return ((values - means[task]) ** 2).mean()


@dataclass(frozen=True)
class TarpVArgs(ObjectiveArgs):
    """tarp-v's key: the discount of the return its heads regress (all suites)."""

    PREFIX: ClassVar[str] = "value."
    gamma: float = declare(fraction(0.4, "discount of the regressed return (all suites)"))


class TarpV(Objective):
    name = "tarp-v"
    requires = frozenset({"rewards"})
    headline = "value/mse"
    Args = TarpVArgs

    def __init__(self, config, info, encoder=None):
        super().__init__(config, info, encoder)
        self.heads = nn.ModuleList(mlp(self.latent, self.common.hidden, 1, layers=1) for _ in info.tasks)

    @classmethod
    def data_gamma(cls, config):
        return TarpVArgs.of(config).gamma

    def predict(self, obs: torch.Tensor, task: torch.Tensor) -> torch.Tensor:
        """Each sample's value under its own task's head: (B,)."""
        z = self.encoder(obs)
        values = torch.cat([head(z) for head in self.heads], 1)  # (B, tasks)
        return values[torch.arange(len(task)), task]

    def loss(self, batch):
        if "return" not in batch:
            raise ValueError(f"{self.name} needs returns in its batches: load the data with "
                             f"OfflineData.load(..., gamma={self.data_gamma(self.config)})")
        target, task = batch["return"], batch["task"]
        mse = ((self.predict(batch["obs"], task) - target) ** 2).mean()
        baseline = within_task_variance(target, task, self.info.num_tasks)
        return mse, {"value/mse": mse.item(), "value/return_var": baseline.item()}
