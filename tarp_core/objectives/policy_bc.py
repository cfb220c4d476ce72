"""policy-bc: one behaviour-cloned policy on all pretraining tasks pooled (the policy-transfer baseline).

Unlike tarp-bc there are no per-task heads: one policy on the shared encoder, shaped as the
downstream learner's, so `tarp transfer --encoder policy-transfer` can start it from the whole policy.
Continuous actions: a SAC-shaped actor (nets/actor.py) regresses the data's actions with its
deterministic output tanh(mean) (actions are taken to lie in [-1, 1], as in every continuous suite
here). Discrete actions: PPO's categorical policy (an MLP to one logit per action, tarp_core.rl.ppo)
trained by cross-entropy. The head's width and depth (`policy.hidden`, `policy.layers`) must match
the downstream actor's (`sac.hidden`, `sac.layers`, or `ppo.hidden`, `ppo.layers`); transfer checks.
"""

from dataclasses import dataclass
from typing import ClassVar, Dict

import torch

import torch.nn.functional as F

from tarp_core.nets.actor import SquashedGaussianActor
from tarp_core.nets.mlp import mlp
from tarp_core.hyperparameters import count, declare
from tarp_core.objectives.base import Objective, ObjectiveArgs


@dataclass(frozen=True)
class PolicyBCArgs(ObjectiveArgs):
    """policy-bc's keys: one policy on all tasks' data, shaped as the downstream learner's (doom: PPO's one layer)."""

    PREFIX: ClassVar[str] = "policy."
    hidden: int = declare(count(256, "the policy's width: must match the downstream sac.hidden (--size small: 256) "
                                     "or ppo.hidden"))
    layers: int = declare(count(2, "the policy's hidden layers: must match sac.layers or ppo.layers"))


class PolicyBC(Objective):
    name = "policy-bc"
    requires = frozenset({"actions"})
    headline = "bc/mse"
    Args = PolicyBCArgs
    suite_defaults = {"doom": {"policy.layers": 1}}  # PPO's policy: one hidden layer of 256 (appendix D)

    def __init__(self, config, info, encoder=None):
        super().__init__(config, info, encoder)
        self.hidden, self.layers = self.args.hidden, self.args.layers
        self.discrete = info.discrete
        # One head for all tasks, so the trivial baseline is one constant action: the mean of the task means,
        # or the most frequent action of all the data.
        if self.discrete:
            self.headline = "bc/accuracy"
            self.logits = mlp(self.latent, self.hidden, info.num_actions, layers=self.layers)
            self.register_buffer("majority", torch.as_tensor(info.action_counts.sum(0).argmax()))
        else:
            self.actor = SquashedGaussianActor(1, self.latent, info.action_dim, self.hidden, self.layers)
            self.register_buffer("action_mean", torch.as_tensor(info.action_mean, dtype=torch.float32).mean(0))

    def predict(self, obs: torch.Tensor) -> torch.Tensor:
        """The policy's deterministic action (continuous), or its logits (discrete)."""
        if self.discrete:
            return self.logits(self.encoder(obs))
        action, _ = self.actor(self.encoder(obs).unsqueeze(0), deterministic=True)
        return action[0]

    def loss(self, batch):
        if self.discrete:
            logits, target = self.predict(batch["obs"]), batch["action"]
            ce = F.cross_entropy(logits, target)
            return ce, {"bc/ce": ce.item(), "bc/accuracy": (logits.argmax(-1) == target).float().mean().item(),
                        "bc/accuracy_majority": (target == self.majority).float().mean().item()}
        target = batch["action"].clamp(-1.0, 1.0)
        mse = ((self.predict(batch["obs"]) - target) ** 2).mean(-1).mean()
        baseline = ((self.action_mean - target) ** 2).mean(-1).mean()
        return mse, {"bc/mse": mse.item(), "bc/mse_mean_action": baseline.item()}

    def checkpoint_extras(self) -> Dict:
        head = self.logits if self.discrete else self.actor.net
        policy = {"actor": {k: v.detach().clone() for k, v in head.state_dict().items()}, "hidden": self.hidden,
                  "layers": self.layers, "action_dim": self.info.action_dim}
        if self.discrete:  # PPO's policy MLP (tarp_core.rl.ppo), by its state-dict names
            policy.update(kind="categorical", num_actions=self.info.num_actions)
        return {"policy": policy}
