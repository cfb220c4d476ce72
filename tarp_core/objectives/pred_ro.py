"""Pred-R+O: pred-o's video prediction plus per-task reward prediction (like PlaNet's reward head).

Each predicted step's state (teacher-forced: the predictor output g_i, which has seen frames
x_0..x_{i-1} and the latent z_i of x_i; open-loop: the predicted embedding e_hat_i, as the paper
code's reward decoders read) feeds one MLP head per task that predicts the reward of the
transition into that step's frame stack. The reward error, averaged over the valid steps and weighted by
pred.reward_weight, is added to pred-o's per-pixel loss. Metrics: pred-o's, plus
pred/reward_mse and pred/reward_mse_mean (the error of predicting the batch's mean
reward, the trivial baseline).
"""

from dataclasses import dataclass

import torch
from torch import nn

from tarp_core.nets.mlp import mlp
from tarp_core.hyperparameters import declare, weight
from tarp_core.objectives.pred_o import PredO, PredOArgs


@dataclass(frozen=True)
class PredROArgs(PredOArgs):
    """pred-r+o's keys: pred-o's and the weight of its reward loss."""

    reward_weight: float = declare(weight(1.0, "reward MSE added to the per-pixel video loss"))


class PredRO(PredO):
    name = "pred-r+o"
    requires = frozenset({"rewards"})
    Args = PredROArgs

    def __init__(self, config, info, encoder=None):
        super().__init__(config, info, encoder)
        self.reward_weight = self.args.reward_weight
        hidden = self.common.hidden
        self.reward_heads = nn.ModuleList(mlp(self.state_dim, hidden, 1, layers=1) for _ in info.tasks)

    def predict_rewards(self, state: torch.Tensor, task: torch.Tensor) -> torch.Tensor:
        """Each sample's own task head on the predictor outputs: (B, h)."""
        outputs = torch.stack([head(state).squeeze(-1) for head in self.reward_heads], 1)  # (B, tasks, h)
        return outputs[torch.arange(len(task), device=task.device), task]

    def loss(self, batch):
        out = self.rollout(batch)
        loss, metrics = self.video_loss(out, batch)
        reward = self.predicted_steps(batch["reward_seq"])
        error = (self.predict_rewards(out.state, batch["task"]) - reward).pow(2)
        reward_mse = self.masked_mean(error, out.mask)
        with torch.no_grad():
            mean = self.masked_mean(reward, out.mask)
            baseline = self.masked_mean((reward - mean).pow(2), out.mask)
        metrics.update({"pred/reward_mse": reward_mse.item(), "pred/reward_mse_mean": baseline.item()})
        return loss + self.reward_weight * reward_mse, metrics
