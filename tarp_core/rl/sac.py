"""Soft actor-critic (Haarnoja et al. 2018) for M agents trained in lockstep.

Tensors carry a leading member axis M: observations (M, B, ...), actions (M, B, A).
Downstream transfer trains one member per seed; the expert trainer one member per task.
Members share each layer's batched matmul but nothing else: every loss is a sum of
per-member terms, so a member's gradients, Adam moments and (with `member_seeds`) its
initial weights and sampling noise are those it would have trained alone.

An optional encoder per member maps image observations to features; when it is trained
(finetune, scratch) the critic's gradient trains it at `sac.encoder_lr` (the actor sees
detached features, as in SAC-AE/DrQ) and a slow-moving copy computes the targets. With a
frozen encoder, callers replay precomputed features and pass no encoder.

`member_state(m)` / `load_member_state(m, state)` move one member's whole training state
(weights, optimiser moments, update count, noise generator) in the layout of a one-member
SAC, so a seed's checkpoint can be resumed alone or in any batch.
"""

import copy
import math
import re
from typing import Dict, List, Optional, Sequence, Union

import torch
from torch import nn

from tarp_core.config import SACArgs, SACTransferArgs
from tarp_core.nets.actor import SquashedGaussianActor
from tarp_core.nets.batched import BatchedMLP

OPTIMIZERS = ("critic_opt", "actor_opt", "alpha_opt")
_ENCODER_NAME = re.compile(r"^(encoders|encoder_targets)\.(\d+)\.")


def _adam(groups, lr):
    try:
        return torch.optim.Adam(groups, lr=lr, fused=True)
    except (RuntimeError, TypeError):  # fused Adam unavailable for these tensors
        return torch.optim.Adam(groups, lr=lr)


class SAC(nn.Module):
    def __init__(self, feature_dim: int, action_dim: int, config: Dict, members: int = 1,
                 encoder: Union[None, nn.Module, Sequence[nn.Module]] = None, train_encoder: bool = False,
                 member_seeds: Optional[Sequence[int]] = None, device: Union[str, torch.device] = "cpu"):
        super().__init__()
        args = SACArgs.of(config)
        hidden, layers = args.hidden, args.layers
        self.members, self.action_dim = members, action_dim
        self.gamma, self.tau = args.gamma, args.tau
        # a transfer's (config.SACTransferArgs); experts train no encoder and have none
        self.encoder_tau = SACTransferArgs.of(config).encoder_tau if "sac.encoder_tau" in config else None
        self.actor_interval = args.actor_update_interval
        self.target_interval = args.target_update_interval
        self.target_entropy = -args.target_entropy_scale * action_dim
        self.device = torch.device(device)

        encoders = [] if encoder is None else [encoder] if isinstance(encoder, nn.Module) else list(encoder)
        if encoders and len(encoders) != members:
            raise ValueError(f"{len(encoders)} encoders for {members} members")
        self.train_encoder = bool(train_encoder and encoders)
        if self.train_encoder and self.encoder_tau is None:
            raise ValueError("a SAC that trains an encoder needs sac.encoder_tau in its config "
                             "(tarp_core.config.sac_config declares it)")
        self.encoders = nn.ModuleList(encoders)
        self.encoder_targets = nn.ModuleList(
            [copy.deepcopy(e).requires_grad_(False) for e in encoders] if self.train_encoder else [])
        if not self.train_encoder:
            for e in encoders:
                e.requires_grad_(False)
        self.actor = SquashedGaussianActor(members, feature_dim, action_dim, hidden, layers)
        self.critic = BatchedMLP(2 * members, feature_dim + action_dim, hidden, 1, layers)  # twin critics
        if member_seeds is not None:
            if len(member_seeds) != members:
                raise ValueError(f"{len(member_seeds)} member seeds for {members} members")
            for m, seed in enumerate(member_seeds):
                self._init_member(m, int(seed))
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        if self.train_encoder:  # the targets start equal to the (possibly re-initialised) encoders
            for target, online in zip(self.encoder_targets, self.encoders):
                target.load_state_dict(online.state_dict())
        self.log_alpha = nn.Parameter(torch.full((members,), math.log(args.initial_temperature)))
        self.to(self.device)
        # One noise generator per member: its actions and target samples do not depend on the batch.
        self.generators: Optional[List[torch.Generator]] = None
        if member_seeds is not None:
            self.generators = [torch.Generator(self.device).manual_seed(int(s) + 7919) for s in member_seeds]

        lr, encoder_lr = args.lr, args.encoder_lr
        critic_groups = [{"params": list(self.critic.parameters())}]
        if self.train_encoder:
            critic_groups.append({"params": [p for e in self.encoders for p in e.parameters()], "lr": encoder_lr})
        self.critic_opt = _adam(critic_groups, lr)
        self.actor_opt = _adam(self.actor.parameters(), lr)
        self.alpha_opt = _adam([self.log_alpha], lr)
        self.updates = 0

    def _init_member(self, m: int, seed: int) -> None:
        """Member m's actor and twin critics drawn from `seed` alone (as a lone SAC would draw them)."""
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.actor.net.reset_member(m)
            self.critic.reset_member(m)
            self.critic.reset_member(self.members + m)

    # training state ---------------------------------------------------------------------
    def training_state(self) -> Dict:
        """Weights, optimiser moments and the update counter: everything to continue training."""
        return {"weights": self.state_dict(), "updates": self.updates,
                "optimizers": [getattr(self, o).state_dict() for o in OPTIMIZERS]}

    def load_training_state(self, state: Dict) -> None:
        self.load_state_dict(state["weights"])
        for name, saved in zip(OPTIMIZERS, state["optimizers"]):
            getattr(self, name).load_state_dict(saved)
        self.updates = int(state["updates"])

    def _member_index(self, name: str, m: int):
        """(name in a one-member SAC, index into this SAC's tensor) of member m's part of `name`,
        or None when the tensor is another member's (its encoder)."""
        match = _ENCODER_NAME.match(name)
        if match:
            if int(match.group(2)) != m:
                return None
            return f"{match.group(1)}.0.{name[match.end():]}", slice(None)
        if name.startswith(("critic.", "critic_target.")):
            return name, torch.tensor([m, self.members + m])
        return name, slice(m, m + 1)  # actor and log_alpha: member axis first

    def member_state(self, m: int) -> Dict:
        """Member m's training state, shaped as a one-member SAC's (see the module docstring)."""
        weights = {}
        for name, tensor in self.state_dict(keep_vars=False).items():
            where = self._member_index(name, m)
            if where is not None:
                weights[where[0]] = tensor[where[1]].detach().cpu().clone()
        names = {id(p): n for n, p in self.named_parameters()}
        moments = {}
        for opt_name in OPTIMIZERS:
            opt = getattr(self, opt_name)
            for group in opt.param_groups:
                for p in group["params"]:
                    where = self._member_index(names[id(p)], m)
                    if where is None or p not in opt.state:
                        continue
                    moments[where[0]] = {k: (v.detach().cpu().clone() if k == "step" else v[where[1]].detach().cpu().clone())
                                         for k, v in opt.state[p].items()}
        generator = self.generators[m].get_state() if self.generators is not None else None
        return {"weights": weights, "moments": moments, "updates": self.updates, "generator": generator}

    @torch.no_grad()
    def load_member_state(self, m: int, state: Dict) -> None:
        """Put a member state (from `member_state` of any SAC of the same sizes) into member m."""
        own = self.state_dict(keep_vars=True)
        for name in own:
            where = self._member_index(name, m)
            if where is None:
                continue
            if where[0] not in state["weights"]:
                raise ValueError(f"the member state has no {where[0]}")
            own[name].data[where[1]] = state["weights"][where[0]].to(self.device)
        names = {id(p): n for n, p in self.named_parameters()}
        for opt_name in OPTIMIZERS:
            opt = getattr(self, opt_name)
            for group in opt.param_groups:
                for p in group["params"]:
                    where = self._member_index(names[id(p)], m)
                    saved = None if where is None else state["moments"].get(where[0])
                    if saved is None:
                        continue
                    slot = opt.state[p]
                    for key, value in saved.items():
                        if key == "step":
                            slot[key] = value.clone().to(slot[key].device if key in slot else value.device)
                            continue
                        if key not in slot:
                            slot[key] = torch.zeros_like(p, memory_format=torch.preserve_format)
                        slot[key][where[1]] = value.to(self.device)
        self.updates = int(state["updates"])
        if self.generators is not None and state.get("generator") is not None:
            self.generators[m].set_state(state["generator"])

    # acting ---------------------------------------------------------------------------
    def features(self, obs: torch.Tensor, target: bool = False) -> torch.Tensor:
        """Encode (M, B, ...) observations to (M, B, D), each member with its own encoder;
        identity without encoders."""
        if not len(self.encoders):
            return obs
        encoders = self.encoder_targets if (target and len(self.encoder_targets)) else self.encoders
        return torch.stack([encoder(obs[m]) for m, encoder in enumerate(encoders)])

    def _noise(self, like: torch.Tensor) -> torch.Tensor:
        """Standard normal noise shaped like (M, B, A), member m's drawn from its own generator."""
        if self.generators is None:
            return torch.randn_like(like)
        shape = like.shape[1:]
        return torch.stack([torch.randn(shape, generator=g, device=like.device, dtype=like.dtype)
                            for g in self.generators])

    def _policy(self, features: torch.Tensor, deterministic: bool = False):
        mean, log_std = self.actor.distribution(features)
        return self.actor.sample(mean, log_std, None if deterministic else self._noise(mean))

    @torch.no_grad()
    def act(self, obs: torch.Tensor, deterministic: bool = False) -> torch.Tensor:
        """Actions (M, A) for one observation per member, obs (M, ...)."""
        features = self.features(obs.unsqueeze(1))
        action, _ = self._policy(features, deterministic=deterministic)
        return action.squeeze(1)

    # learning -------------------------------------------------------------------------
    def _q(self, critic, features, actions):
        x = torch.cat([features, actions], dim=-1)
        return critic(torch.cat([x, x], dim=0)).view(2, self.members, -1)

    def update(self, obs, action, reward, discount, next_obs) -> Dict[str, torch.Tensor]:
        """One gradient step of every member. discount = gamma * (1 - terminated), shaped (M, B) like
        reward. Returns per-member metrics, tensors of shape (M,)."""
        alpha = self.log_alpha.exp().detach().unsqueeze(1)
        with torch.no_grad():
            next_features = self.features(next_obs, target=True)
            next_action, next_log_prob = self._policy(next_features)
            target_q = self._q(self.critic_target, next_features, next_action).min(0).values
            target = reward + discount * (target_q - alpha * next_log_prob)

        features = self.features(obs)
        q = self._q(self.critic, features, action)
        critic_losses = (q - target.unsqueeze(0)).pow(2).mean(-1).sum(0)  # (M,): twin losses summed
        self.critic_opt.zero_grad(set_to_none=True)
        critic_losses.sum().backward()
        self.critic_opt.step()
        metrics = {"critic_loss": critic_losses.detach(), "q": q.detach().mean(-1).mean(0)}

        if self.updates % self.actor_interval == 0:
            features = features.detach()
            self.critic.requires_grad_(False)  # the actor's loss needs no critic weight gradients
            new_action, log_prob = self._policy(features)
            q_pi = self._q(self.critic, features, new_action).min(0).values
            actor_losses = (alpha * log_prob - q_pi).mean(-1)
            self.actor_opt.zero_grad(set_to_none=True)
            actor_losses.sum().backward()
            self.actor_opt.step()
            self.critic.requires_grad_(True)

            alpha_losses = (self.log_alpha.exp().unsqueeze(1) * (-log_prob.detach() - self.target_entropy)).mean(-1)
            self.alpha_opt.zero_grad(set_to_none=True)
            alpha_losses.sum().backward()
            self.alpha_opt.step()
            metrics.update(actor_loss=actor_losses.detach(), alpha=alpha[:, 0],
                           entropy=-log_prob.detach().mean(-1))

        if self.updates % self.target_interval == 0:
            with torch.no_grad():
                torch._foreach_lerp_(list(self.critic_target.parameters()), list(self.critic.parameters()), self.tau)
                for target, online in zip(self.encoder_targets, self.encoders):
                    torch._foreach_lerp_(list(target.parameters()), list(online.parameters()), float(self.encoder_tau))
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
