"""Soft actor-critic (Haarnoja et al. 2018) for M agents trained in lockstep.

Tensors carry a leading member axis M: observations (M, B, ...), actions (M, B, A).
M = 1 for downstream transfer; the expert trainer uses one member per task.
An optional encoder maps image observations to features; when it is trained
(finetune, scratch) the critic's gradient trains it (the actor sees detached
features, as in SAC-AE/DrQ) and a slow-moving copy computes the targets. With a
frozen encoder, callers replay precomputed features and pass `encoder=None`.
"""

import copy
import math
from typing import Dict, Optional

import torch
from torch import nn

from tarp_core.nets.actor import SquashedGaussianActor
from tarp_core.nets.batched import BatchedMLP


def _adam(params, lr):
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError):  # fused Adam unavailable for these tensors
        return torch.optim.Adam(params, lr=lr)


class SAC(nn.Module):
    def __init__(self, feature_dim: int, action_dim: int, config: Dict, members: int = 1,
                 encoder: Optional[nn.Module] = None, train_encoder: bool = False):
        super().__init__()
        hidden, layers = int(config["sac.hidden"]), int(config["sac.layers"])
        self.members, self.action_dim = members, action_dim
        self.gamma = float(config["sac.gamma"])
        self.tau = float(config["sac.tau"])
        self.encoder_tau = float(config.get("sac.encoder_tau", 0.05))
        self.actor_interval = int(config["sac.actor_update_interval"])
        self.target_interval = int(config["sac.target_update_interval"])
        self.target_entropy = -float(config["sac.target_entropy_scale"]) * action_dim

        self.encoder = encoder
        self.train_encoder = bool(train_encoder and encoder is not None)
        self.actor = SquashedGaussianActor(members, feature_dim, action_dim, hidden, layers)
        self.critic = BatchedMLP(2 * members, feature_dim + action_dim, hidden, 1, layers)  # twin critics
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.encoder_target = copy.deepcopy(encoder).requires_grad_(False) if self.train_encoder else None
        if encoder is not None and not self.train_encoder:
            encoder.requires_grad_(False)
        self.log_alpha = nn.Parameter(torch.full((members,), math.log(float(config["sac.initial_temperature"]))))

        lr = float(config["sac.lr"])
        critic_params = list(self.critic.parameters())
        if self.train_encoder:
            critic_params += list(encoder.parameters())
        self.critic_opt = _adam(critic_params, lr)
        self.actor_opt = _adam(self.actor.parameters(), lr)
        self.alpha_opt = _adam([self.log_alpha], lr)
        self.updates = 0

    def training_state(self) -> Dict:
        """Weights, optimiser moments and the update counter: everything to continue training."""
        return {"weights": self.state_dict(), "updates": self.updates,
                "optimizers": [o.state_dict() for o in (self.critic_opt, self.actor_opt, self.alpha_opt)]}

    def load_training_state(self, state: Dict) -> None:
        self.load_state_dict(state["weights"])
        for optimizer, saved in zip((self.critic_opt, self.actor_opt, self.alpha_opt), state["optimizers"]):
            optimizer.load_state_dict(saved)
        self.updates = int(state["updates"])

    # acting ---------------------------------------------------------------------------
    def features(self, obs: torch.Tensor, target: bool = False) -> torch.Tensor:
        """Encode (M, B, ...) observations to (M, B, D); identity without an encoder."""
        encoder = self.encoder_target if (target and self.encoder_target is not None) else self.encoder
        if encoder is None:
            return obs
        m, b = obs.shape[:2]
        return encoder(obs.reshape(m * b, *obs.shape[2:])).reshape(m, b, -1)

    @torch.no_grad()
    def act(self, obs: torch.Tensor, deterministic: bool = False) -> torch.Tensor:
        """Actions (M, A) for one observation per member, obs (M, ...)."""
        features = self.features(obs.unsqueeze(1))
        action, _ = self.actor(features, deterministic=deterministic)
        return action.squeeze(1)

    # learning -------------------------------------------------------------------------
    def _q(self, critic, features, actions):
        x = torch.cat([features, actions], dim=-1)
        return critic(torch.cat([x, x], dim=0)).view(2, self.members, -1)

    def update(self, obs, action, reward, discount, next_obs) -> Dict[str, torch.Tensor]:
        """One gradient step. discount = gamma * (1 - terminated), shaped (M, B) like reward."""
        alpha = self.log_alpha.exp().detach().unsqueeze(1)
        with torch.no_grad():
            next_features = self.features(next_obs, target=True)
            next_action, next_log_prob = self.actor(next_features)
            target_q = self._q(self.critic_target, next_features, next_action).min(0).values
            target = reward + discount * (target_q - alpha * next_log_prob)

        features = self.features(obs)
        q = self._q(self.critic, features, action)
        critic_loss = (q - target.unsqueeze(0)).pow(2).mean(-1).sum()
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()
        metrics = {"critic_loss": critic_loss.detach(), "q": q.detach().mean()}

        if self.updates % self.actor_interval == 0:
            features = features.detach()
            self.critic.requires_grad_(False)  # the actor's loss needs no critic weight gradients
            new_action, log_prob = self.actor(features)
            q_pi = self._q(self.critic, features, new_action).min(0).values
            actor_loss = (alpha * log_prob - q_pi).mean(-1).sum()
            self.actor_opt.zero_grad(set_to_none=True)
            actor_loss.backward()
            self.actor_opt.step()
            self.critic.requires_grad_(True)

            alpha_loss = (self.log_alpha.exp().unsqueeze(1) * (-log_prob.detach() - self.target_entropy)).mean(-1).sum()
            self.alpha_opt.zero_grad(set_to_none=True)
            alpha_loss.backward()
            self.alpha_opt.step()
            metrics.update(actor_loss=actor_loss.detach(), alpha=alpha.mean(), entropy=-log_prob.detach().mean())

        if self.updates % self.target_interval == 0:
            with torch.no_grad():
                torch._foreach_lerp_(list(self.critic_target.parameters()), list(self.critic.parameters()), self.tau)
                if self.encoder_target is not None:
                    torch._foreach_lerp_(list(self.encoder_target.parameters()), list(self.encoder.parameters()),
                                         self.encoder_tau)
        self.updates += 1
        return metrics

    def update_matmul_flops(self, batch: int) -> int:
        """Matmul FLOPs of one update that also updates the actor, on replayed features.

        A forward pass costs F; its weight gradients F again; its input gradients F less
        the first layer's share where the input needs no gradient.
        """
        critic, actor = self.critic.matmul_flops(batch), self.actor.net.matmul_flops(batch)
        critic_first = self.critic.matmul_flops(batch, first_layer_only=True)
        actor_first = self.actor.net.matmul_flops(batch, first_layer_only=True)
        target = critic + actor                              # target Q of the next action (no gradients)
        critic_step = 3 * critic - critic_first              # Q forward, weight and input gradients
        actor_step = 3 * actor - actor_first + 2 * critic    # actor fwd/bwd through Q's forward and input grads
        return target + critic_step + actor_step
