"""The lockstep off-policy loop. Downstream transfer: SAC (or SQIL, tarp_core.rl.sqil) on a target task with
a pretrained, scratch or oracle representation, for several seeds at once; and expert training
(tarp_core.rl.expert_training: its members are tasks, observed as the oracle sees them, through `fit`).

Every step count here is in environment steps (agent steps x action repeat), the x axis of
the learning curves. With a frozen encoder each observation is encoded once when it is
collected and the replay buffer holds 256-d features, not images.

Seeds train together as the members of one batched SAC (tarp_core.rl.sac): each seed has its
own env and evaluation env (stepping in worker processes while the learner updates), its own
replay buffer, numpy generator (warm-up actions, batch draws) and noise generator, and its own
run in the store. A seed's run does not depend on which seeds share its batch.

This is a library of already-built things: the run layer (tarp_core.runs.transfer.learners) resolves the
representation and its env options, builds the members' envs, opens (or reopens) each seed's store
run and records its end; here

    batch = SACTransfer(rep, envs, config, seeds, device, imitation)   # before any run opens
    agent_files = batch.train(runs, folders, resumed, task=task, progress=progress)

A run is resumable: at every `checkpoint_every` env steps (default: each evaluation) each seed's
whole state (its SAC member, replay, generators, counters, the actions of its unfinished
episode) is written atomically to `<its folder>/resume.pt`, stamped with the run's identity. A
resumed member (its run reopened) drops the metric rows logged after that checkpoint, rebuilds
the env by replaying the episode's actions from its seeded reset and continues; on CPU with the
same thread count its rows equal an uninterrupted run's. Every episode resets from a seed drawn
from (seed, episode index), so an env's state is a function of what the checkpoint holds.
"""

import copy
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence

import numpy as np
import torch

from tarp_core.data.datasets import episode_seed
from tarp_core.checkpoint_identity import IDENTITY_KEY, run_identity
from tarp_core.config import SACArgs, SACTransferArgs, TransferArgs
from tarp_core.encoders import atomic_save
from tarp_core.errors import BadInput
from tarp_core.progress import ProgressFn, no_progress
from tarp_core.env_roles import EVAL
from tarp_core.objectives.augment import RL_SHIFT_PAD, shift_frames
from tarp_core.rl.evaluate import evaluation_metrics
from tarp_core.rl.member_envs import lockstep_episodes
from tarp_core.rl.replay import FeatureReplay, FrameReplay, cat_members
from tarp_core.rl.representation import Representation
from tarp_core.rl.resume_state import AGENT_FILE, FORMAT, RESUME_FILE, obs_digest, refuse_foreign_files, saved_state
from tarp_core.rl.sac import SAC



def encoder_seed(seed: int) -> int:
    """The seed a scratch encoder (and a member's SAC networks) are drawn from."""
    return int(np.random.SeedSequence([int(seed), 1]).generate_state(1)[0])


class _Agent:
    """What the agents of a batch see and store: the representation, action scaling, observation
    encoding. (SQIL's demos read `rep`, `low`, `normalise` and `state_dim` from it.)"""

    def __init__(self, rep: Representation, action_space, state_dim: int, device: torch.device):
        self.rep, self.state_dim, self.device = rep, state_dim, device
        self.low = np.asarray(action_space.low, np.float32)
        self.high = np.asarray(action_space.high, np.float32)
        if rep.actor is not None and not (np.all(self.low == -1.0) and np.all(self.high == 1.0)):
            raise BadInput("policy-transfer needs actions in [-1, 1] (the pretrained policy's tanh range)")
        if rep.kind == "frozen":
            rep.encoder.requires_grad_(False).eval().to(device)

    @torch.no_grad()
    def observe(self, obs, info):
        """The vector stored and acted on: state, frozen features, or the raw uint8 stack (numpy)."""
        if self.rep.kind == "oracle":
            return self.rep.state(info["state"])
        if self.rep.kind == "frozen":
            return self.rep.encoder(torch.from_numpy(obs).unsqueeze(0).to(self.device))[0].cpu().numpy()
        return obs

    def scale(self, action):
        return self.low + (action + 1.0) * 0.5 * (self.high - self.low)  # [-1, 1] -> env bounds

    def normalise(self, action):
        return 2.0 * (action - self.low) / (self.high - self.low) - 1.0


@dataclass
class _Member:
    """One seed of the batch: its run, generators, replay and the state of its current episode."""

    seed: int
    run: object
    rng: np.random.Generator
    replay: object
    folder: Path
    resumed: bool = False          # the run existed: it continues from its checkpoint, if it has one
    episode: int = 0
    episode_return: float = 0.0
    episode_actions: List[np.ndarray] = field(default_factory=list)
    obs: Optional[np.ndarray] = None
    x: Optional[np.ndarray] = None
    last_eval: float = float("nan")


@dataclass
class _Progress:
    env_steps: int = 0
    agent_steps: int = 0


class SACTransfer:
    """One batch of seeds: SAC (SQIL with `imitation`) with representation `rep` on the members' envs.

    `envs` holds one (train, eval) env pair per seed (see tarp_core.rl.member_envs), already built
    with `rep.env_options`; `config` is the run's whole config (the learner's hyperparameters and what
    the run records beside them: "algo", ...). Making it resets the envs, builds the agents and
    attaches `imitation`'s demos (tarp_core.rl.sqil.SQILDemos, prepared): what can be refused is
    refused before any run opens.
    """

    def __init__(self, rep: Representation, envs, config: Dict, seeds: Sequence[int], device: torch.device,
                 imitation=None):
        self.rep, self.envs, self.config, self.imitation = rep, envs, config, imitation
        self.seeds = [int(s) for s in seeds]
        self.device = device
        first = envs.reset({m: episode_seed(seed, 0) for m, seed in enumerate(self.seeds)})
        self.state_dim = first[0][1]["state"].shape[0]
        self.has_success = "success" in first[0][1]
        self.obs_space, self.action_space = envs.spaces()
        self.agent = _Agent(rep, self.action_space, self.state_dim, device)
        if imitation is not None:
            imitation.attach(self.agent)  # demo transitions in the agent's representation (encoded once)
        self.sac = _build_sac(rep, self.agent, config, self.seeds, self.obs_space, self.action_space, device)

    def train(self, runs: Sequence, folders: Sequence[Path], resumed: Sequence[bool], *, task: str,
              progress: ProgressFn = no_progress) -> List[Path]:
        """Train the seeds, each logging to its opened run (tarp_core.store.ActiveRun), in the order of
        `seeds`; returns each seed's agent file. `folders` hold each seed's checkpoints; a `resumed` seed
        continues from its folder's resume state when there is one (else it starts again at step 0).
        The runs are the caller's to finish (or end, when this raises)."""
        algo = self.config["algo"]
        label = f"transfer {self.rep.label}{'' if algo == 'sac' else ' ' + algo} {task} seed" + \
            ("s " + ",".join(map(str, self.seeds)) if len(self.seeds) > 1 else f" {self.seeds[0]}")
        members = self.fit(runs, folders, resumed, label=label, progress=progress)
        return [_save_agent(member, self.sac, m) for m, member in enumerate(members)]

    def fit(self, runs: Sequence, folders: Sequence[Path], resumed: Sequence[bool], *, label: str,
            progress: ProgressFn = no_progress,
            on_evaluation: Optional[Callable[[int, List[float]], bool]] = None) -> List["_Member"]:
        """The loop itself, as `train` runs it, without saving agents (expert training keeps its own
        files): `on_evaluation(env_steps, returns)` is called after each evaluation with every member's
        mean return, and training stops there when it returns True."""
        members = _members(runs, folders, resumed, self.seeds, self.rep, self.config, self.obs_space,
                           self.action_space, self.state_dim, self.device)
        clock = _restore(members, self.sac, self.envs, self.agent, self.rep, self.config)
        _train(members, self.sac, self.envs, self.agent, self.rep, self.config, clock,
               self.rep.env_options["action_repeat"], self.has_success, self.imitation, progress, label,
               on_evaluation or (lambda env_steps, returns: False))
        return members


def _build_sac(rep, agent, config, seeds, obs_space, action_space, device) -> SAC:
    """The batched SAC: one member per seed, each drawn from its own seed."""
    action_dim = action_space.shape[0]
    member_seeds = [encoder_seed(seed) for seed in seeds]
    if rep.kind == "oracle":
        return SAC(agent.state_dim, action_dim, config, members=len(seeds), member_seeds=member_seeds, device=device)
    if rep.kind == "frozen":
        return SAC(rep.encoder.latent, action_dim, config, members=len(seeds), member_seeds=member_seeds,
                   device=device)
    encoders = []
    for member_seed in member_seeds:
        encoder = copy.deepcopy(rep.encoder)
        if rep.scratch:  # each seed draws its own random encoder
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(member_seed)
                for module in encoder.modules():
                    if hasattr(module, "reset_parameters"):
                        module.reset_parameters()
        encoders.append(encoder)
    sac = SAC(rep.encoder.latent, action_dim, config, members=len(seeds), encoder=encoders, train_encoder=True,
              member_seeds=member_seeds, device=device)
    if rep.actor is not None:  # policy-transfer: every member starts from the pretrained actor
        with torch.no_grad():
            own = sac.actor.net.state_dict(keep_vars=True)
            for name, value in rep.actor.items():
                if name not in own or tuple(own[name].shape[1:]) != tuple(value.shape[1:]):
                    raise BadInput(f"the policy of run {rep.parent_run} does not fit this SAC actor: its {name} is "
                                   f"{tuple(value.shape[1:])}, the actor's "
                                   f"{tuple(own[name].shape[1:]) if name in own else 'missing'} (was its data of "
                                   f"another action size than the env's {action_dim}?)")
                own[name].data[:] = value[:1].to(device)
    return sac


def _members(runs, folders, resumed, seeds, rep, config, obs_space, action_space, state_dim, device) -> List[_Member]:
    """Each seed's (opened) run, its folder and an empty replay buffer."""
    capacity, action_dim = SACArgs.of(config).buffer_size, action_space.shape[0]
    frame_stack = rep.env_options["frame_stack"]
    members = []
    for seed, run, folder, again in zip(seeds, runs, folders, resumed):
        if rep.kind == "trained":
            c, h, w = obs_space.shape
            replay = FrameReplay(capacity, (c // frame_stack, h, w), frame_stack, action_dim, device=device)
        else:
            dim = state_dim if rep.kind == "oracle" else rep.encoder.latent
            replay = FeatureReplay(capacity, 1, dim, action_dim, device=device)
        members.append(_Member(seed, run, np.random.default_rng(seed), replay, Path(folder), resumed=bool(again)))
    return members


def _identity(member: _Member) -> Dict:
    return run_identity(member.run, member.run.config)  # runtime keys do not enter it


def _restore(members, sac, envs, agent, rep, config) -> _Progress:
    """Start every member at step 0, or load each resumed member's checkpoint and rebuild its env."""
    saved = {}
    for m, member in enumerate(members):
        state = saved_state(member.folder, _identity(member)) if member.resumed else None
        if state is not None:
            saved[m] = state
    steps = {state["env_steps"] for state in saved.values()}
    if len(steps) > 1 or (saved and len(saved) != len(members)):
        raise BadInput("the seeds of one batch must resume from the same step: resume them one at a time")
    for member in members:
        if not member.resumed:
            refuse_foreign_files(member.folder)
    if not saved:
        for member in members:
            if member.resumed:
                member.run.truncate_metrics(-1)  # stopped before its first checkpoint: it starts again
        _start_episodes(members, envs, agent)
        return _Progress()
    clock = _Progress(saved[0]["env_steps"], saved[0]["agent_steps"])
    for m, member in enumerate(members):
        state = saved[m]
        member.run.truncate_metrics(clock.env_steps)
        sac.load_member_state(m, state["sac"])
        member.replay.load_state_dict(state["replay"])
        member.rng.bit_generator.state = state["rng"]
        member.episode, member.episode_return = state["episode"], state["episode_return"]
        member.episode_actions = list(state["episode_actions"])
        member.last_eval = state["last_eval"]
    # Rebuild each env: its episode's seeded reset, then the actions it had taken.
    current = envs.reset({m: episode_seed(member.seed, member.episode) for m, member in enumerate(members)})
    for step in range(max(len(member.episode_actions) for member in members)):
        todo = {m: member.episode_actions[step] for m, member in enumerate(members)
                if step < len(member.episode_actions)}
        for m, (obs, _, _, _, info) in envs.step(todo).items():
            current[m] = (obs, info)
    for m, member in enumerate(members):
        obs, info = current[m]
        if obs_digest(obs) != saved[m]["obs_digest"]:
            raise BadInput(f"run {member.run.id}: the env did not come back to its checkpointed state (it is not "
                           "deterministic given its seed and actions); it cannot be resumed")
        member.obs, member.x = obs, agent.observe(obs, info)
    return clock


def _start_episodes(members, envs, agent, which: Optional[List[int]] = None) -> None:
    """Reset the named members' envs (default: all) for their next episode, seeded by its index."""
    which = list(range(len(members))) if which is None else which
    started = envs.reset({m: episode_seed(members[m].seed, members[m].episode) for m in which})
    for m, (obs, info) in started.items():
        member = members[m]
        member.obs, member.x = obs, agent.observe(obs, info)
        member.episode_return, member.episode_actions = 0.0, []
        if isinstance(member.replay, FrameReplay):
            member.replay.start_episode(obs[-obs.shape[0] // member.replay.frame_stack:])


def _act(sac, members, xs: Dict[int, np.ndarray], deterministic: bool, device) -> np.ndarray:
    """Actions (M, A) in [-1, 1] for the members' current observations (others get zeros)."""
    template = next(iter(xs.values()))
    batch = np.zeros((len(members), *np.shape(template)), dtype=np.asarray(template).dtype)
    for m, x in xs.items():
        batch[m] = x
    return sac.act(torch.from_numpy(batch).to(device), deterministic=deterministic).cpu().numpy()


def _evaluate(members, sac, envs, agent, config, env_steps, has_success) -> List[float]:
    """Evaluate every member, log its eval/return, eval/return_std (and eval/success), and return the
    members' returns."""
    episodes = TransferArgs.of(config).eval_episodes

    def act(current):
        xs = {m: agent.observe(obs, info) for m, (obs, info) in current.items()}
        actions = _act(sac, members, xs, True, agent.device)
        return {m: agent.scale(actions[m]) for m in current}

    seeds = {m: member.seed * 1000 + env_steps for m, member in enumerate(members)}
    results = lockstep_episodes(envs, act, list(range(len(members))), episodes, seeds, EVAL)
    for m, member in enumerate(members):
        values = {f"eval/{k}": v for k, v in evaluation_metrics(results[m], has_success).items()}
        member.run.log(env_steps, values)
        member.last_eval = values["eval/return"]
    return [member.last_eval for member in members]


def _sample(members, imitation, batch: int, shift: int = 0):
    """One update batch per member, stacked on the member axis: (obs, action, reward, not_done, next_obs);
    with `shift`, each frame stack of obs and next_obs randomly shifted by up to that many pixels (DrQ),
    the offsets drawn from the member's generator (so a resumed run draws what an uninterrupted one does)."""
    parts = []
    for member in members:
        if imitation is None:
            part = member.replay.sample(batch, member.rng)
        else:  # SQIL: demos (reward 1) and the agent's own steps (reward 0)
            part = imitation.sample(member.replay, batch, member.rng)
        if shift:  # frames (1, B, C, H, W): the member axis of one
            obs, action, reward, not_done, next_obs = part
            offsets = torch.from_numpy(member.rng.integers(-shift, shift + 1, (2, obs.shape[1], 2)))
            part = (shift_frames(obs[0], offsets[0]).unsqueeze(0), action, reward, not_done,
                    shift_frames(next_obs[0], offsets[1]).unsqueeze(0))
        parts.append(part)
    return tuple(cat_members(column) for column in zip(*parts))


def _train(members, sac, envs, agent, rep, config, clock, repeat, has_success, imitation, progress, label,
           stop_after):
    loop, sac_args = TransferArgs.of(config), SACArgs.of(config)
    total, initial, eval_every = loop.steps, sac_args.initial_steps, loop.eval_every
    checkpoint_every = loop.checkpoint_every or eval_every
    batch, update_every = sac_args.batch_size, sac_args.update_every
    gamma, algo = sac_args.gamma, config["algo"]
    log_every = loop.log_every
    shift = RL_SHIFT_PAD if rep.kind == "trained" and SACTransferArgs.of(config).augment == "shift" else 0
    device = agent.device
    if clock.env_steps == 0 and stop_after(0, _evaluate(members, sac, envs, agent, config, 0, has_success)):
        return
    started, start_steps = time.time(), clock.env_steps
    while clock.env_steps < total:
        if clock.env_steps < initial and rep.actor is None:  # a pretrained policy acts from the start
            actions = np.stack([member.rng.uniform(-1.0, 1.0, agent.low.shape).astype(np.float32)
                                for member in members])
        else:
            actions = _act(sac, members, {m: member.x for m, member in enumerate(members)}, False, device)
        env_actions = [agent.scale(a) for a in actions]
        envs.step_async(dict(enumerate(env_actions)))
        clock.agent_steps += 1
        clock.env_steps += repeat
        if clock.env_steps >= initial and clock.agent_steps % update_every == 0 and clock.agent_steps > 1:
            o, a, r, not_done, o2 = _sample(members, imitation, batch, shift)  # while the envs step
            metrics = sac.update(o, a, r, gamma * not_done, o2)
            if clock.agent_steps % log_every == 0:
                for m, member in enumerate(members):
                    member.run.log(clock.env_steps, {f"{algo}/{k}": float(v[m]) for k, v in metrics.items()})
        results = envs.step_wait()
        ended = []
        for m, member in enumerate(members):
            next_obs, reward, terminated, truncated, next_info = results[m]
            next_x = agent.observe(next_obs, next_info)
            action = actions[m]
            if isinstance(member.replay, FrameReplay):
                member.replay.add(action, reward, terminated, next_obs[-next_obs.shape[0] // member.replay.frame_stack:])
            else:
                member.replay.add(member.x[None], action[None], np.array([reward]), np.array([terminated]),
                                  next_x[None])
            member.episode_return += float(reward)
            member.episode_actions.append(env_actions[m])
            member.obs, member.x = next_obs, next_x
            if terminated or truncated:
                member.run.log(clock.env_steps, {"train/return": member.episode_return})
                member.episode += 1
                ended.append(m)
        if ended:
            _start_episodes(members, envs, agent, ended)
        if clock.env_steps % eval_every < repeat and stop_after(
                clock.env_steps, _evaluate(members, sac, envs, agent, config, clock.env_steps, has_success)):
            return
        if clock.env_steps % checkpoint_every < repeat and clock.env_steps < total:
            for m, member in enumerate(members):
                _save_resume(member, sac, m, clock)
        rate = (clock.env_steps - start_steps) * len(members) / max(time.time() - started, 1e-9)
        progress(label, clock.env_steps, total, ret=float(np.mean([m.last_eval for m in members])), sps=rate)
    if total % eval_every >= repeat:
        stop_after(clock.env_steps, _evaluate(members, sac, envs, agent, config, clock.env_steps, has_success))


def _save_resume(member: _Member, sac: SAC, m: int, clock: _Progress) -> None:
    """Everything member m needs to continue, written atomically (metrics flushed first)."""
    member.run.flush()
    atomic_save({"format": FORMAT, IDENTITY_KEY: _identity(member), "env_steps": clock.env_steps,
                 "agent_steps": clock.agent_steps, "sac": sac.member_state(m), "replay": member.replay.state_dict(),
                 "rng": member.rng.bit_generator.state, "episode": member.episode,
                 "episode_return": member.episode_return, "episode_actions": list(member.episode_actions),
                 "obs_digest": obs_digest(member.obs), "last_eval": member.last_eval},
                member.folder / RESUME_FILE)


def _save_agent(member: _Member, sac: SAC, m: int) -> Path:
    """The trained agent (a one-member SAC's weights), the run's checkpoint file (the run layer records it
    and removes the resume state)."""
    return atomic_save({"sac": sac.member_state(m)["weights"], "config": dict(member.run.config),
                        IDENTITY_KEY: _identity(member)}, member.folder / AGENT_FILE)
