"""TARP-CQL: per-task offline SAC with the CQL(H) regulariser (Kumar et al. 2020) on the shared latent.

Per task: a tanh-Gaussian policy head, two Q heads, their Polyak-averaged target copies
(cql.tau) and an entropy temperature tuned towards the target entropy -|A|
(x cql.target_entropy_scale). All tasks' heads are evaluated as members of batched MLPs
and each sample reads its own task's output. One optimiser step minimises the sum of

  critic:      for each Q: (Q(s,a) - y)^2 + cql.alpha * [logsumexp_j (Q(s,a_j) - log p(a_j)) - Q(s,a)],
               y = r + gamma (1 - terminal) (min target Q(s',a') - temperature * log pi(a'|s')),
               a_j: cql.action_samples uniform actions, as many pi(.|s) and as many pi(.|s') actions
               (importance weighted by their densities, as CQL(H) does);
  actor:       temperature * log pi(a|s) - min Q(s,a), a ~ pi(.|s) reparameterised, the Q heads and
               their input latent held fixed;
  temperature: -log temperature * (log pi(a|s) + target entropy).

Which encoder each loss trains, `cql.critic_encoder`:
  "own" (the default; the paper's L_TARP-CQL trains phi through the policy objective, and its code
        gives the critics networks of their own): the policy's encoder, the one transferred, is
        trained by the actor loss alone; the critics read frames through an encoder of their own
        (the same architecture, trained by the critic loss) and the target critics through its
        Polyak-averaged copy (cql.tau), as SAC's target networks; the actor's Q values reach neither
        that encoder nor the Q heads.
  "shared" (tarp's earlier reading): one encoder, the transferred one, trained by the critic and the
        actor losses; next_obs is encoded without gradient by that same encoder for the target critics.
In both, the policy at s' (the Bellman target's a') reads next_obs through the policy's encoder.
Logs cql/critic_loss (Bellman error, mean of the two Qs), cql/cql_term, cql/actor_loss,
cql/alpha (the mean entropy temperature, not the CQL weight), cql/q_data and cql/entropy.

Discrete actions (the doom suite) use discrete SAC (Christodoulou 2019) with the discrete
CQL(H) regulariser, rather than a double-DQN target, because it keeps the continuous version's
structure and what trains each encoder (as `cql.critic_encoder` says): the same heads (a
categorical policy, two Q heads with targets, a tuned temperature) and losses, each Q head outputting one value per action, so the expectations
over pi and the logsumexp over actions are exact sums instead of samples:

  critic:      for each Q: (Q(s,a) - y)^2 + cql.alpha * [logsumexp_a Q(s,a) - Q(s,a_data)],
               y = r + gamma (1 - terminal) sum_a' pi(a'|s') (min target Q(s',a') - temperature log pi(a'|s'));
  actor:       sum_a pi(a|s) (temperature log pi(a|s) - min Q(s,a)), Q held fixed;
  temperature: -log temperature * (target entropy - H(pi(.|s))), target entropy
               cql.target_entropy_scale * DISCRETE_ENTROPY_FRACTION * log |A|.
"""

import copy
import math
from dataclasses import dataclass
from typing import ClassVar

import torch
from torch import nn
from torch.func import functional_call

from tarp_core.errors import BadInput
from tarp_core.hyperparameters import choice, count, declare, fraction, rate, weight
from tarp_core.nets.batched import BatchedLinear, BatchedMLP
from tarp_core.nets.distributions import tanh_gaussian
from tarp_core.objectives.base import Objective, ObjectiveArgs, augment_shift

LOG_STD_RANGE = (-5.0, 2.0)
# Discrete target entropy as a fraction of the uniform policy's log |A|. Christodoulou's 0.98
# asks for a near-uniform policy, so the temperature keeps growing once CQL separates the Q
# values (and the soft values, the Bellman targets, grow with it); half leaves room for a
# peaked policy. Not tuned: chosen by that argument, not by a long-run comparison.
DISCRETE_ENTROPY_FRACTION = 0.5
CRITIC_ENCODERS = ("own", "shared")


class TaskCritics(nn.Module):
    """Two Q heads per task as 2*tasks batched members. The first layer is split into a
    latent part (computed once per sample) and an action part (once per action)."""

    def __init__(self, tasks: int, latent: int, action_dim: int, hidden: int, layers: int):
        super().__init__()
        self.tasks, members = tasks, 2 * tasks
        self.latent_in = BatchedLinear(members, latent, hidden)
        self.action_in = nn.Parameter(torch.empty(members, action_dim, hidden))
        bound = 1.0 / math.sqrt(latent + action_dim)  # as one Linear over [latent, action]
        nn.init.uniform_(self.action_in, -bound, bound)
        with torch.no_grad():
            self.latent_in.weight.uniform_(-bound, bound)
            self.latent_in.bias.uniform_(-bound, bound)
        self.rest = nn.ModuleList([BatchedLinear(members, hidden, hidden) for _ in range(layers - 1)]
                                  + [BatchedLinear(members, hidden, 1)])

    def forward(self, z: torch.Tensor, actions: torch.Tensor, task: torch.Tensor) -> torch.Tensor:
        """z (B, latent), actions (B, K, A), task (B,) -> Q values (2, B, K)."""
        members = 2 * self.tasks
        batch, k, _ = actions.shape
        hz = self.latent_in(z.unsqueeze(0).expand(members, -1, -1))                 # (M, B, H)
        ha = torch.bmm(actions.reshape(1, batch * k, -1).expand(members, -1, -1), self.action_in)
        h = torch.relu(hz.unsqueeze(2) + ha.view(members, batch, k, -1)).flatten(1, 2)  # (M, B*K, H)
        for i, linear in enumerate(self.rest):
            h = linear(h)
            if i < len(self.rest) - 1:
                h = torch.relu(h)
        q = h.view(2, self.tasks, batch, k)
        return q[:, task, torch.arange(batch, device=q.device)]


class TaskPolicy(nn.Module):
    """A tanh-Gaussian policy head per task (batched members)."""

    def __init__(self, tasks: int, latent: int, action_dim: int, hidden: int, layers: int):
        super().__init__()
        self.tasks, self.action_dim = tasks, action_dim
        self.net = BatchedMLP(tasks, latent, hidden, 2 * action_dim, layers=layers)

    def forward(self, z: torch.Tensor, task: torch.Tensor, samples: int):
        """Reparameterised actions (B, samples, A) in [-1, 1] and their log-densities (B, samples)."""
        out = self.net(z.unsqueeze(0).expand(self.tasks, -1, -1))[task, torch.arange(len(task))]
        mean, log_std = out.chunk(2, -1)
        log_std = log_std.clamp(*LOG_STD_RANGE)
        noise = torch.randn(len(task), samples, self.action_dim)
        return tanh_gaussian(mean.unsqueeze(1), log_std.unsqueeze(1), noise)


class DiscreteHeads(nn.Module):
    """Per task a categorical policy (logits over the actions) and two Q heads (one value per
    action), as batched members: the policy of tasks members, the critics of 2*tasks."""

    def __init__(self, tasks: int, latent: int, num_actions: int, hidden: int, layers: int, members: int):
        super().__init__()
        self.tasks, self.members = tasks, members
        self.net = BatchedMLP(members, latent, hidden, num_actions, layers=layers)

    def forward(self, z: torch.Tensor, task: torch.Tensor) -> torch.Tensor:
        """z (B, latent), task (B,) -> (members // tasks, B, actions): each sample's own task's heads."""
        out = self.net(z.unsqueeze(0).expand(self.members, -1, -1))
        return out.view(self.members // self.tasks, self.tasks, len(task), -1)[:, task, torch.arange(len(task))]


@dataclass(frozen=True)
class TarpCQLArgs(ObjectiveArgs):
    """tarp-cql's keys (CQL's regulariser weight 3 on dmc and driving, 1 on doom)."""

    PREFIX: ClassVar[str] = "cql."
    augment_shift: int = augment_shift(4, "random-shift padding: obs and next_obs shifted independently (DrQ)")
    alpha: float = declare(weight(3.0, "CQL regulariser weight (dmc and driving; 1 on doom)"))
    action_samples: int = declare(count(1, "uniform, pi(.|s) and pi(.|s') actions each in the logsumexp "
                                           "(continuous actions; discrete sums all)"))
    gamma: float = declare(fraction(0.99, "SAC discount"))
    tau: float = declare(fraction(0.005, "Polyak rate of the target Q heads"))
    initial_temperature: float = declare(rate(1.0, "entropy temperature, tuned towards -scale * dim(A)"))
    target_entropy_scale: float = declare(rate(1.0))
    layers: int = declare(count(1, "hidden layers of the policy and Q heads (width \"hidden\")"))
    critic_encoder: str = declare(choice("own", CRITIC_ENCODERS, "own: critics have their own encoder; shared: "
                                                                 "the policy's (tarp's earlier)"))


class TarpCQL(Objective):
    name = "tarp-cql"
    requires = frozenset({"rewards"})
    image_keys = ("obs", "next_obs")
    headline = "cql/critic_loss"
    Args = TarpCQLArgs
    suite_defaults = {"doom": {"cql.alpha": 1.0}}

    def __init__(self, config, info, encoder=None):
        super().__init__(config, info, encoder)
        args = self.args
        hidden, layers = self.common.hidden, args.layers
        tasks, actions = info.num_tasks, info.action_dim
        self.discrete = info.discrete
        self.alpha = args.alpha
        self.samples = args.action_samples  # continuous only: discrete sums all actions
        self.gamma, self.tau = args.gamma, args.tau
        scale = args.target_entropy_scale
        if self.discrete:
            if not info.num_actions or info.num_actions < 2:
                raise BadInput(f"{self.name} needs at least 2 discrete actions; the datasets have {info.num_actions}")
            self.target_entropy = scale * DISCRETE_ENTROPY_FRACTION * math.log(info.num_actions)
            self.policy = DiscreteHeads(tasks, self.latent, info.num_actions, hidden, layers, members=tasks)
            self.critics = DiscreteHeads(tasks, self.latent, info.num_actions, hidden, layers, members=2 * tasks)
        else:
            self.target_entropy = -scale * actions
            self.policy = TaskPolicy(tasks, self.latent, actions, hidden, layers)
            self.critics = TaskCritics(tasks, self.latent, actions, hidden, layers)
            self.uniform_log_density = -actions * math.log(2.0)  # uniform on [-1, 1]^A
        self.target_critics = copy.deepcopy(self.critics).requires_grad_(False)
        self.log_temperature = nn.Parameter(
            torch.full((tasks,), math.log(args.initial_temperature)))
        self.own_critic_encoder = args.critic_encoder == "own"
        if self.own_critic_encoder:  # built last: "shared" draws the same initial weights as before
            self.critic_encoder = type(self.encoder).from_spec(self.encoder.spec)
            self.target_critic_encoder = copy.deepcopy(self.critic_encoder).requires_grad_(False)

    def _encode(self, batch):
        """(policy latent of obs, critic latent of obs, policy latent of next_obs, target critic latent of
        next_obs); the last two without gradient. With a shared encoder the critic's are the policy's."""
        z = self.encoder(batch["obs"])
        with torch.no_grad():
            z_next = self.encoder(batch["next_obs"])
        if not self.own_critic_encoder:
            return z, z, z_next, z_next
        with torch.no_grad():
            zc_next = self.target_critic_encoder(batch["next_obs"])
        return z, self.critic_encoder(batch["obs"]), z_next, zc_next

    @property
    def sample_kwargs(self):
        return {"next_obs": True}

    def _fixed_critics(self, z, actions, task):
        """Q values through detached critic weights: gradients reach only the actions."""
        params = {k: v.detach() for k, v in self.critics.named_parameters()}
        return functional_call(self.critics, params, (z, actions, task))

    def loss(self, batch):
        critic_loss, actor_loss, temperature_loss, metrics = self.losses(batch)
        return critic_loss + actor_loss + temperature_loss, metrics

    def losses(self, batch):
        """(critic loss, actor loss, temperature loss, metrics): what `loss` sums, apart to say which
        parameters each one trains."""
        if self.discrete:
            return self._discrete_losses(batch)
        return self._continuous_losses(batch)

    def _continuous_losses(self, batch):
        task, action, n = batch["task"], batch["action"], self.samples
        temperature = self.log_temperature.exp()[task]
        z, zc, z_next, zc_next = self._encode(batch)
        with torch.no_grad():
            next_actions, next_log_prob = self.policy(z_next, task, n)
            target_q = self.target_critics(zc_next, next_actions[:, :1], task).min(0).values[:, 0]
            not_done = 1.0 - batch["terminal"].float()
            y = batch["reward"] + self.gamma * not_done * (target_q - temperature * next_log_prob[:, 0])
            random_actions = torch.rand(len(task), n, action.shape[-1]) * 2 - 1

        actions, log_prob = self.policy(z, task, n)

        # Q at s of: the data action, n uniform, n pi(.|s) and n pi(.|s') actions.
        candidates = torch.cat([action.unsqueeze(1), random_actions, actions.detach(), next_actions], 1)
        q = self.critics(zc, candidates, task)                                 # (2, B, 1 + 3n)
        q_data = q[:, :, 0]
        densities = torch.cat([torch.full_like(log_prob, self.uniform_log_density), log_prob.detach(),
                               next_log_prob], 1)
        cql_term = (torch.logsumexp(q[:, :, 1:] - densities, -1) - q_data).mean(1)  # (2,)
        bellman = ((q_data - y) ** 2).mean(1)                                   # (2,)
        critic_loss = (bellman + self.alpha * cql_term).sum()

        q_policy = self._fixed_critics(zc.detach(), actions, task).min(0).values  # (B, n)
        actor_loss = (temperature.detach().unsqueeze(1) * log_prob - q_policy).mean()
        temperature_loss = -(self.log_temperature[task].unsqueeze(1)
                             * (log_prob.detach() + self.target_entropy)).mean()

        return critic_loss, actor_loss, temperature_loss, {
            "cql/critic_loss": bellman.mean().item(), "cql/cql_term": cql_term.mean().item(),
            "cql/actor_loss": actor_loss.item(), "cql/alpha": self.log_temperature.exp().mean().item(),
            "cql/q_data": q_data.mean().item(), "cql/entropy": -log_prob.mean().item()}

    def _discrete_losses(self, batch):
        """Discrete SAC + CQL(H), exact over the actions (see the module docstring)."""
        task, action = batch["task"], batch["action"]
        temperature = self.log_temperature.exp()[task]
        z, zc, z_next, zc_next = self._encode(batch)
        with torch.no_grad():
            next_log_pi = torch.log_softmax(self.policy(z_next, task)[0], -1)      # (B, A)
            target_q = self.target_critics(zc_next, task).min(0).values              # (B, A)
            next_v = (next_log_pi.exp() * (target_q - temperature.unsqueeze(1) * next_log_pi)).sum(-1)
            y = batch["reward"] + self.gamma * (1.0 - batch["terminal"].float()) * next_v

        q = self.critics(zc, task)                                                   # (2, B, A)
        q_data = q.gather(2, action.view(1, -1, 1).expand(2, -1, 1))[..., 0]        # (2, B)
        cql_term = (torch.logsumexp(q, -1) - q_data).mean(1)                        # (2,)
        bellman = ((q_data - y) ** 2).mean(1)                                        # (2,)
        critic_loss = (bellman + self.alpha * cql_term).sum()

        # The actor reads the Q values without gradient (as _fixed_critics does for continuous
        # actions); its gradient reaches the policy's encoder through the policy logits.
        log_pi = torch.log_softmax(self.policy(z, task)[0], -1)
        pi = log_pi.exp()
        q_policy = q.detach().min(0).values
        actor_loss = (pi * (temperature.detach().unsqueeze(1) * log_pi - q_policy)).sum(-1).mean()
        entropy = -(pi * log_pi).sum(-1)
        temperature_loss = -(self.log_temperature[task] * (self.target_entropy - entropy.detach())).mean()

        return critic_loss, actor_loss, temperature_loss, {
            "cql/critic_loss": bellman.mean().item(), "cql/cql_term": cql_term.mean().item(),
            "cql/actor_loss": actor_loss.item(), "cql/alpha": self.log_temperature.exp().mean().item(),
            "cql/q_data": q_data.mean().item(), "cql/entropy": entropy.mean().item()}

    @torch.no_grad()
    def after_step(self):
        pairs = [(self.critics, self.target_critics)]
        if self.own_critic_encoder:
            pairs.append((self.critic_encoder, self.target_critic_encoder))
        for online, target in pairs:
            for p, tp in zip(online.parameters(), target.parameters()):
                tp.lerp_(p, self.tau)
