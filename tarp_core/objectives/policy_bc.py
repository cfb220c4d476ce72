"""policy-bc: one behaviour-cloned policy on all pretraining tasks pooled (the policy-transfer baseline).

Unlike tarp-bc there are no per-task heads: a single SAC-shaped actor (nets/actor.py)
on the shared encoder regresses the data's actions with its deterministic output
tanh(mean), so `tarp transfer --encoder policy-transfer` can start SAC from the whole
policy. The head's width and depth (`policy.hidden`, `policy.layers`) must match the
downstream SAC actor (`sac.hidden`, `sac.layers`); transfer checks. Actions are taken
to lie in [-1, 1], as they do in every continuous suite here.
"""

from dataclasses import dataclass
from typing import ClassVar, Dict

import torch

from tarp_core.errors import BadInput
from tarp_core.nets.actor import SquashedGaussianActor
from tarp_core.hyperparameters import count, declare
from tarp_core.objectives.base import Objective, ObjectiveArgs


@dataclass(frozen=True)
class PolicyBCArgs(ObjectiveArgs):
    """policy-bc's keys: one SAC actor on all tasks' data, shaped as the downstream SAC's."""

    PREFIX: ClassVar[str] = "policy."
    hidden: int = declare(count(256, "the actor's width: must match the downstream sac.hidden (--size small: 256)"))
    layers: int = declare(count(2, "the actor's hidden layers: must match sac.layers"))


class PolicyBC(Objective):
    name = "policy-bc"
    requires = frozenset({"actions"})
    headline = "bc/mse"
    Args = PolicyBCArgs

    def __init__(self, config, info, encoder=None):
        super().__init__(config, info, encoder)
        if info.discrete:
            raise BadInput("policy-bc pretrains a SAC policy and needs continuous actions; "
                           f"suite {info.suite} has discrete actions")
        self.hidden, self.layers = self.args.hidden, self.args.layers
        self.actor = SquashedGaussianActor(1, self.latent, info.action_dim, self.hidden, self.layers)
        # One head for all tasks, so the trivial baseline is one constant action: the mean of the task means.
        self.register_buffer("action_mean", torch.as_tensor(info.action_mean, dtype=torch.float32).mean(0))

    def predict(self, obs: torch.Tensor) -> torch.Tensor:
        action, _ = self.actor(self.encoder(obs).unsqueeze(0), deterministic=True)
        return action[0]

    def loss(self, batch):
        target = batch["action"].clamp(-1.0, 1.0)
        mse = ((self.predict(batch["obs"]) - target) ** 2).mean(-1).mean()
        baseline = ((self.action_mean - target) ** 2).mean(-1).mean()
        return mse, {"bc/mse": mse.item(), "bc/mse_mean_action": baseline.item()}

    def checkpoint_extras(self) -> Dict:
        return {"policy": {"actor": {k: v.detach().clone() for k, v in self.actor.net.state_dict().items()},
                           "hidden": self.hidden, "layers": self.layers, "action_dim": self.info.action_dim}}
