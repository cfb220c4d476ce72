"""Proximal policy optimisation (Schulman et al. 2017) for discrete actions, as the paper uses on ViZDoom.

A categorical policy head and a value head, each an MLP (`ppo.hidden` units, `ppo.layers`
hidden layers, ReLU), read the same input: precomputed features (a frozen encoder, or the
true state), or uint8 images through an encoder that the PPO loss trains (finetune,
scratch). Rollouts of `ppo.buffer_size` steps are scored with GAE(lambda) and used for
`ppo.epochs` epochs of minibatches of `ppo.batch_size` (frames randomly shifted, `ppo.augment`, when
the encoder trains); the loss is the clipped surrogate
plus `ppo.value_coef` x value error minus `ppo.entropy_coef` x entropy, gradients clipped
to `ppo.max_grad_norm` (hyperparameters declared in tarp_core.config.PPO).

`Loop` is the one environment loop, resumable (its state_dict, restore): tarp_core.rl.onpolicy runs it
with the representation's `observe` and checkpoints it; `train(env, ppo, observe, steps, ...)` runs one
from the start, as the tests do on a gymnasium task.
Episodes cut by a time limit are bootstrapped: the value of the observation at the cut is
added, discounted, to the last reward, so truncation is not mistaken for an ending.
"""

from typing import Callable, Dict, List, Optional

import numpy as np
import torch
from torch import nn
from torch.distributions import Categorical

from tarp_core.config import PPOArgs
from tarp_core.data.datasets import episode_seed
from tarp_core.errors import BadInput
from tarp_core.nets.mlp import mlp
from tarp_core.objectives.augment import RL_SHIFT_PAD, random_shift
from tarp_core.rl.resume_state import obs_digest


def gae(rewards: np.ndarray, values: np.ndarray, dones: np.ndarray, last_value: float, gamma: float,
        lam: float):
    """(advantages, returns) of one rollout by generalised advantage estimation.

    `dones[t]` is 1 when the episode ended after step t (the next value is then not used);
    `last_value` is V of the observation after the rollout's last step.
    """
    n = len(rewards)
    advantages = np.zeros(n, np.float32)
    running = 0.0
    for t in range(n - 1, -1, -1):
        next_value = last_value if t == n - 1 else values[t + 1]
        not_done = 1.0 - float(dones[t])
        delta = rewards[t] + gamma * next_value * not_done - values[t]
        running = delta + gamma * lam * not_done * running
        advantages[t] = running
    return advantages, (advantages + values).astype(np.float32)


class Rollout:
    """One rollout of `size` steps: inputs (features or uint8 images), actions, log-probabilities, values."""

    def __init__(self, size: int, input_shape, input_dtype):
        self.size = size
        dtype = torch.uint8 if np.dtype(input_dtype) == np.uint8 else torch.float32
        self.x = torch.zeros((size,) + tuple(input_shape), dtype=dtype)
        self.actions = torch.zeros(size, dtype=torch.int64)
        self.log_probs = torch.zeros(size)
        self.values = np.zeros(size, np.float32)
        self.rewards = np.zeros(size, np.float32)
        self.dones = np.zeros(size, np.float32)
        self.n = 0

    @property
    def full(self) -> bool:
        return self.n == self.size

    def add(self, x, action: int, log_prob: float, value: float, reward: float, done: bool) -> None:
        i = self.n
        self.x[i] = torch.as_tensor(x)
        self.actions[i], self.log_probs[i] = int(action), float(log_prob)
        self.values[i], self.rewards[i], self.dones[i] = value, reward, float(done)
        self.n += 1

    def finish(self, last_value: float, gamma: float, lam: float) -> None:
        advantages, returns = gae(self.rewards, self.values, self.dones, last_value, gamma, lam)
        self.advantages, self.returns = torch.from_numpy(advantages), torch.from_numpy(returns)

    def clear(self) -> None:
        self.n = 0

    def state_dict(self) -> Dict:
        """The steps added since the last clear (copies: a slice would save the whole buffer)."""
        n = self.n
        return {"n": n, "x": self.x[:n].clone(), "actions": self.actions[:n].clone(),
                "log_probs": self.log_probs[:n].clone(), "values": torch.from_numpy(self.values[:n].copy()),
                "rewards": torch.from_numpy(self.rewards[:n].copy()), "dones": torch.from_numpy(self.dones[:n].copy())}

    def load_state_dict(self, state: Dict) -> None:
        n = int(state["n"])
        self.x[:n], self.actions[:n], self.log_probs[:n] = state["x"], state["actions"], state["log_probs"]
        self.values[:n], self.rewards[:n], self.dones[:n] = (state[k].numpy() for k in ("values", "rewards", "dones"))
        self.n = n


def _init_linear(module: nn.Sequential, out_gain: float) -> None:
    """Orthogonal weights (gain sqrt 2 in hidden layers), zero biases; a small last layer keeps the
    first policy near uniform."""
    linears = [m for m in module if isinstance(m, nn.Linear)]
    for i, layer in enumerate(linears):
        nn.init.orthogonal_(layer.weight, out_gain if i == len(linears) - 1 else np.sqrt(2))
        nn.init.zeros_(layer.bias)


class PPO(nn.Module):
    """Policy and value heads over `input_dim` features (after `encoder`, when one is given)."""

    def __init__(self, input_dim: int, num_actions: int, config: Dict, encoder: Optional[nn.Module] = None):
        super().__init__()
        args = PPOArgs.of(config)
        hidden, layers = args.hidden, args.layers
        self.num_actions = num_actions
        self.gamma, self.lam = args.gamma, args.gae_lambda
        self.clip, self.epochs = args.clip, args.epochs
        self.batch_size = args.batch_size
        self.value_coef, self.entropy_coef = args.value_coef, args.entropy_coef
        self.max_grad_norm = args.max_grad_norm
        self.normalize_advantage = args.normalize_advantage
        self.encoder = encoder
        # an encoder PPO trains sees each minibatch randomly shifted (RAD); acting sees the frames as they are
        self.shift = RL_SHIFT_PAD if encoder is not None and args.augment == "shift" else 0
        self.policy = mlp(input_dim, hidden, num_actions, layers=layers)
        self.value = mlp(input_dim, hidden, 1, layers=layers)
        _init_linear(self.policy, 0.01)
        _init_linear(self.value, 1.0)
        groups = [{"params": list(self.policy.parameters()) + list(self.value.parameters()), "lr": args.lr}]
        if encoder is not None:
            groups.append({"params": list(encoder.parameters()), "lr": args.encoder_lr})
        self.optimizer = torch.optim.Adam(groups, eps=1e-5)
        self.updates = 0

    def heads(self, x: torch.Tensor):
        """(Categorical policy, value (B,)) of a batch of inputs."""
        z = self.encoder(x) if self.encoder is not None else x.float()
        return Categorical(logits=self.policy(z)), self.value(z).squeeze(-1)

    @torch.no_grad()
    def act(self, x, deterministic: bool = False, generator: Optional[torch.Generator] = None):
        """(action, log-probability, value) for one input (no batch axis)."""
        dist, value = self.heads(torch.as_tensor(x).unsqueeze(0))
        if deterministic:
            action = dist.probs.argmax(-1)
        else:
            action = torch.multinomial(dist.probs, 1, generator=generator).squeeze(-1)
        return int(action), float(dist.log_prob(action)), float(value)

    @torch.no_grad()
    def value_of(self, x) -> float:
        return float(self.heads(torch.as_tensor(x).unsqueeze(0))[1])

    def update(self, rollout: Rollout, generator: Optional[torch.Generator] = None) -> Dict[str, float]:
        """`epochs` passes of clipped-surrogate minibatch updates over a finished rollout."""
        n = rollout.n
        advantages = rollout.advantages[:n]
        if self.normalize_advantage and n > 1:
            advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
        totals = {"ppo/policy_loss": 0.0, "ppo/value_loss": 0.0, "ppo/entropy": 0.0, "ppo/approx_kl": 0.0,
                  "ppo/clip_fraction": 0.0}
        batches = 0
        params = [p for group in self.optimizer.param_groups for p in group["params"]]
        for _ in range(self.epochs):
            order = torch.randperm(n, generator=generator)
            for start in range(0, n, self.batch_size):
                idx = order[start:start + self.batch_size]
                dist, value = self.heads(random_shift(rollout.x[idx], self.shift, generator))  # pad 0: as stored
                log_prob = dist.log_prob(rollout.actions[idx])
                log_ratio = log_prob - rollout.log_probs[idx]
                ratio = log_ratio.exp()
                adv = advantages[idx]
                policy_loss = -torch.min(ratio * adv, ratio.clamp(1 - self.clip, 1 + self.clip) * adv).mean()
                value_loss = 0.5 * (value - rollout.returns[idx]).pow(2).mean()
                entropy = dist.entropy().mean()
                loss = policy_loss + self.value_coef * value_loss - self.entropy_coef * entropy
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                nn.utils.clip_grad_norm_(params, self.max_grad_norm)
                self.optimizer.step()
                with torch.no_grad():
                    totals["ppo/policy_loss"] += float(policy_loss)
                    totals["ppo/value_loss"] += float(value_loss)
                    totals["ppo/entropy"] += float(entropy)
                    totals["ppo/approx_kl"] += float(((ratio - 1) - log_ratio).mean())
                    totals["ppo/clip_fraction"] += float(((ratio - 1).abs() > self.clip).float().mean())
                batches += 1
        self.updates += 1
        return {k: v / max(batches, 1) for k, v in totals.items()}


class Loop:
    """PPO's one environment loop: `ppo` acting on `env` through `observe(obs, info)` (the policy's input),
    rollouts of `rollout`'s size, `action_repeat` env steps per agent step. Episode i resets the env from
    episode_seed(seed, i), so what the env does is a function of the seed and the actions taken.

    `state_dict()`, between two steps, is all it needs to continue (the PPO module, its optimiser, the
    unfinished rollout, the generator, the counters and the actions of the unfinished episode); a new Loop
    over a fresh env `restore(state)`s it, bringing the env back by replaying those actions after the
    episode's seeded reset, and then runs as the uninterrupted loop would have.
    """

    def __init__(self, env, ppo: PPO, observe: Callable, rollout: Rollout, seed: int = 0, action_repeat: int = 1):
        self.env, self.ppo, self.observe, self.rollout = env, ppo, observe, rollout
        self.seed, self.action_repeat = int(seed), int(action_repeat)
        self.generator = torch.Generator().manual_seed(self.seed)
        self.env_steps, self.episode, self.episode_return = 0, 0, 0.0
        self.episode_actions: List[int] = []
        self.obs = self.x = None  # set by the first episode's reset (run) or by restore

    def _start_episode(self) -> None:
        obs, info = self.env.reset(seed=episode_seed(self.seed, self.episode))
        self.obs, self.x = obs, self.observe(obs, info)
        self.episode_return, self.episode_actions = 0.0, []

    def run(self, steps: int, on_step: Callable = lambda env_steps: None,
            log: Callable = lambda step, metrics: None, checkpoint: Optional[Callable] = None,
            checkpoint_every: int = 0) -> int:
        """Run to `steps` environment steps; returns them. `on_step(env_steps)` is called after every step
        (evaluation, progress), then, every `checkpoint_every` env steps before the last,
        `checkpoint(self.state_dict())`; `log(env_steps, metrics)` gets episode returns ("train/return")
        and each update's losses. The rollout is reused, so its memory is allocated once."""
        ppo, rollout, repeat = self.ppo, self.rollout, self.action_repeat
        if self.x is None:
            rollout.clear()
            self._start_episode()
        while self.env_steps < steps:
            action, log_prob, value = ppo.act(self.x, generator=self.generator)
            obs, reward, terminated, truncated, info = self.env.step(action)
            self.env_steps += repeat
            self.episode_return += reward
            self.episode_actions.append(action)
            next_x = self.observe(obs, info)
            if truncated and not terminated:  # a time limit, not an ending: bootstrap from the cut
                reward += ppo.gamma * ppo.value_of(next_x)
            rollout.add(self.x, action, log_prob, value, reward, terminated or truncated)
            self.obs, self.x = obs, next_x
            if terminated or truncated:
                log(self.env_steps, {"train/return": self.episode_return})
                self.episode += 1
                self._start_episode()
            if rollout.full:
                rollout.finish(ppo.value_of(self.x), ppo.gamma, ppo.lam)
                log(self.env_steps, ppo.update(rollout, self.generator))
                rollout.clear()
            on_step(self.env_steps)
            if checkpoint is not None and checkpoint_every and self.env_steps % checkpoint_every < repeat \
                    and self.env_steps < steps:
                checkpoint(self.state_dict())
        return self.env_steps

    def state_dict(self) -> Dict:
        """Everything the loop needs to continue from here (tensors, numbers and lists only)."""
        return {"env_steps": self.env_steps, "episode": self.episode, "episode_return": float(self.episode_return),
                "episode_actions": [int(a) for a in self.episode_actions], "obs_digest": obs_digest(self.obs),
                "generator": self.generator.get_state(), "module": self.ppo.state_dict(),
                "optimizer": self.ppo.optimizer.state_dict(), "updates": self.ppo.updates,
                "rollout": self.rollout.state_dict()}

    def restore(self, state: Dict) -> None:
        """Continue from `state` (a state_dict() of the same run): load it, then bring the env back."""
        self.ppo.load_state_dict(state["module"])
        self.ppo.optimizer.load_state_dict(state["optimizer"])
        self.ppo.updates = int(state["updates"])
        self.rollout.load_state_dict(state["rollout"])
        self.generator.set_state(state["generator"])
        self.env_steps, self.episode = int(state["env_steps"]), int(state["episode"])
        actions = [int(a) for a in state["episode_actions"]]
        self._start_episode()
        for action in actions:  # the unfinished episode, replayed from its seeded reset
            obs, _, _, _, info = self.env.step(action)
            self.obs, self.x = obs, self.observe(obs, info)
        self.episode_return, self.episode_actions = float(state["episode_return"]), actions
        if obs_digest(self.obs) != state["obs_digest"]:
            raise BadInput("the env did not come back to its checkpointed state (it is not deterministic "
                           "given its seed and actions); this run cannot be resumed")


def train(env, ppo: PPO, observe: Callable, steps: int, rollout: Rollout, seed: int = 0, action_repeat: int = 1,
          on_step: Callable = lambda env_steps: None, log: Callable = lambda step, metrics: None) -> int:
    """Run PPO on `env` for `steps` environment steps from the start, without checkpoints (see Loop);
    returns them."""
    return Loop(env, ppo, observe, rollout, seed, action_repeat).run(steps, on_step, log)
