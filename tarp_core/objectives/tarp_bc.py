"""TARP-BC: per-task behaviour-cloning heads on the shared encoder (paper section 4).

Continuous actions: MSE (or Gaussian NLL with `bc.loss=gaussian`) of each task's MLP head.
Discrete actions: a categorical head trained by cross-entropy. With `bc.sequence=h > 1`
(the driving setting) an LSTM per task predicts the next h actions from the latent.
The baseline metric is the error of predicting each task's mean action (for discrete
actions, the accuracy of predicting each task's most frequent action).
"""

import math
from dataclasses import dataclass
from typing import ClassVar

import torch
import torch.nn.functional as F
from torch import nn

from tarp_core.hyperparameters import choice, count, declare
from tarp_core.nets.mlp import mlp
from tarp_core.objectives.base import Objective, ObjectiveArgs

LOG_STD_RANGE = (-5.0, 2.0)


class SequenceHead(nn.Module):
    """An LSTM fed the latent at each of `steps` steps, with a linear output per step."""

    def __init__(self, latent: int, hidden: int, out: int, steps: int):
        super().__init__()
        self.steps = steps
        self.lstm = nn.LSTM(latent, hidden, batch_first=True)
        self.out = nn.Linear(hidden, out)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        h, _ = self.lstm(z.unsqueeze(1).expand(-1, self.steps, -1))
        return self.out(h)  # (B, steps, out)


@dataclass(frozen=True)
class TarpBCArgs(ObjectiveArgs):
    """tarp-bc's keys (an 8-step action sequence from a 512-wide LSTM on driving)."""

    PREFIX: ClassVar[str] = "bc."
    loss: str = declare(choice("mse", ("mse", "gaussian"), "continuous actions: MSE or Gaussian NLL"))
    sequence: int = declare(count(1, ">1: an LSTM predicts that many future actions"))
    lstm_hidden: int = declare(count(512, "the sequence head's LSTM width"))


class TarpBC(Objective):
    name = "tarp-bc"
    requires = frozenset({"actions"})
    Args = TarpBCArgs
    suite_defaults = {"driving": {"bc.sequence": 8}}  # the LSTM (512) predicting 8-step action sequences

    def __init__(self, config, info, encoder=None):
        super().__init__(config, info, encoder)
        self.loss_kind = self.args.loss
        self.sequence = self.args.sequence
        hidden = self.common.hidden
        self.discrete = info.discrete
        self.action_dim = info.action_dim
        if self.discrete:
            out = info.num_actions
            self.headline = "bc/accuracy"
            self.register_buffer("majority", torch.as_tensor(info.action_counts).argmax(1))
        else:
            out = self.action_dim * (2 if self.loss_kind == "gaussian" else 1)
            self.headline = "bc/mse"
            self.register_buffer("action_mean", torch.as_tensor(info.action_mean, dtype=torch.float32))
        if self.sequence > 1:
            heads = [SequenceHead(self.latent, self.args.lstm_hidden, out, self.sequence) for _ in info.tasks]
        else:
            heads = [mlp(self.latent, hidden, out, layers=1) for _ in info.tasks]
        self.heads = nn.ModuleList(heads)

    @property
    def sample_kwargs(self):
        return {"horizon": self.sequence} if self.sequence > 1 else {}

    def predict(self, obs: torch.Tensor, task: torch.Tensor) -> torch.Tensor:
        """Each sample's own task head output: (B, out) or (B, sequence, out)."""
        z = self.encoder(obs)
        outputs = torch.stack([head(z) for head in self.heads], 1)  # (B, tasks, ...)
        return outputs[torch.arange(len(task), device=task.device), task]

    def loss(self, batch):
        task = batch["task"]
        out = self.predict(batch["obs"], task)
        if self.sequence > 1:
            target, mask = batch["actions_seq"], batch["mask_seq"]
        else:
            target, mask = batch["action"], None

        def masked_mean(x):  # x: (B,) or (B, sequence)
            return x.mean() if mask is None else (x * mask).sum() / mask.sum().clamp(min=1)

        if self.discrete:
            logits = out.flatten(0, -2) if out.dim() > 2 else out
            ce = F.cross_entropy(logits, target.reshape(-1), reduction="none").view(target.shape)
            correct = (out.argmax(-1) == target).float()
            majority = self.majority[task]
            majority = majority.unsqueeze(1) if target.dim() > 1 else majority
            loss = masked_mean(ce)
            metrics = {"bc/ce": loss.item(), "bc/accuracy": masked_mean(correct).item(),
                       "bc/accuracy_majority": masked_mean((majority == target).float()).item()}
            return loss, metrics

        mean = out[..., :self.action_dim]
        mse = masked_mean(((mean - target) ** 2).mean(-1))
        baseline = self.action_mean[task]
        baseline = baseline.unsqueeze(1) if target.dim() > 2 else baseline
        metrics = {"bc/mse": mse.item(),
                   "bc/mse_mean_action": masked_mean(((baseline - target) ** 2).mean(-1)).item()}
        if self.loss_kind == "gaussian":
            log_std = out[..., self.action_dim:].clamp(*LOG_STD_RANGE)
            nll = 0.5 * ((target - mean) / log_std.exp()) ** 2 + log_std + 0.5 * math.log(2 * math.pi)
            loss = masked_mean(nll.sum(-1))
            metrics["bc/nll"] = loss.item()
            return loss, metrics
        return mse, metrics
