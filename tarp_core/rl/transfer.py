"""Downstream transfer: SAC (or SQIL, tarp_core.rl.sqil) on a target task with a pretrained, scratch or
oracle representation, for several seeds at once.

Every step count here is in environment steps (agent steps x action repeat), the x axis of
the learning curves. With a frozen encoder each observation is encoded once when it is
collected and the replay buffer holds 256-d features, not images.

Seeds train together as the members of one batched SAC (tarp_core.rl.sac): each seed has its
own env and evaluation env (stepping in worker processes while the learner updates), its own
replay buffer, numpy generator (warm-up actions, batch draws) and noise generator, and its own
run in the store. A seed's run does not depend on which seeds share its batch.

A run is resumable: at every `checkpoint_every` env steps (default: each evaluation) each seed's
whole state (its SAC member, replay, generators, counters, the actions of its unfinished
episode) is written atomically to `<checkpoint root>/transfer-<run id>[-<store>]/resume.pt`,
stamped with the run's identity. `resume_transfer` reopens the run, drops the metric rows
logged after that checkpoint, rebuilds the env by replaying the episode's actions from its
seeded reset and continues; on CPU with the same thread count its rows equal an uninterrupted
run's. Every episode resets from a seed drawn from (seed, episode index), so an env's state is
a function of what the checkpoint holds.
"""

import copy
import hashlib
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import numpy as np
import torch

from tarp_core.checkpoint_identity import IDENTITY_KEY, check_identity, identity, store_uid
from tarp_core.devices import RUNTIME_KEYS, describe_device, resolve_device
from tarp_core.encoders import atomic_save
from tarp_core.envs import get_suite, make
from tarp_core.errors import BadInput
from tarp_core.progress import ProgressFn, no_progress
from tarp_core.rl.member_envs import EVAL, EnvSpec, MemberEnvs, lockstep_episodes
from tarp_core.rl.replay import FeatureReplay, FrameReplay
from tarp_core.rl.sac import SAC

BASELINES = ("scratch", "oracle", "policy-transfer")
RESUME_FILE, AGENT_FILE = "resume.pt", "agent.pt"
FORMAT = 1


@dataclass
class Representation:
    """What the agent sees: `kind` is oracle | frozen | trained (finetune or scratch)."""

    kind: str
    label: str                     # the method name reports group by
    encoder: Optional[torch.nn.Module] = None
    parent_run: Optional[int] = None
    checkpoint: Optional[Dict] = None
    actor: Optional[Dict] = None   # policy-transfer: the pretrained SAC actor's weights
    scratch: bool = False          # the encoder is drawn at random per seed
    env_options: Dict = field(default_factory=dict)  # make's image_size, frame_stack, action_repeat for it


def requested_env_options(config: Optional[Dict]) -> Dict[str, int]:
    """The observation settings a transfer's config asks for (`--set env.image_size=N`, ...; the keys of
    tarp_core.envs.ENV_OPTIONS), as make's options; the rest follow the encoder or the suite."""
    from tarp_core.envs import env_options

    return env_options({k: v for k, v in (config or {}).items() if k.startswith("env.")})[0]


def resolve_representation(source: str, suite: str, finetune: bool, store=None,
                           config: Optional[Dict] = None) -> Representation:
    """`scratch`, `oracle`, `policy-transfer[:<run id>]`, a pretrain run id or an encoder checkpoint path.

    policy-transfer needs the SAC `config` (its actor must fit the pretrained policy) and the
    store; while the store holds no policy that fits, its representation has no encoder yet (a check,
    not a result: tarp_core.runs.transfer pretrains the policy first).

    The env the agent sees (`env_options`) is the suite's, with the config's `env.*` keys
    (`--set env.image_size=32`, as the data was collected); an encoder is checked against it.
    """
    from tarp_core.encoders import load_encoder
    from tarp_core.nets import ConvEncoder
    from tarp_core.rl import policy_transfer

    s = get_suite(suite)
    asked = requested_env_options(config)
    options = {"image_size": s.image_size, "frame_stack": s.frame_stack, "action_repeat": s.action_repeat, **asked}
    expect = {"image_size": options["image_size"], "channels": s.channels, "frame_stack": options["frame_stack"]}
    if policy_transfer.is_policy_transfer(source):
        if store is None or config is None:
            raise BadInput("policy-transfer needs the experiment store and the SAC config")
        run_id = policy_transfer.policy_run(source, suite, config, store)
        if run_id is None:
            return Representation("trained", policy_transfer.NAME, env_options=options)
        encoder, ckpt, actor = policy_transfer.load_policy(run_id, store, expect, suite)
        return Representation("trained", policy_transfer.NAME, encoder, parent_run=run_id, checkpoint=ckpt,
                              actor=actor, env_options=options)
    if source == "oracle":
        if finetune:
            raise BadInput("--finetune needs an encoder; the oracle baseline learns from the true state")
        return Representation("oracle", "oracle", env_options=options)
    if source == "scratch":
        encoder = ConvEncoder(image_size=options["image_size"], in_channels=s.channels * options["frame_stack"],
                              frame_stack=options["frame_stack"])
        return Representation("trained", "scratch", encoder, scratch=True, env_options=options)
    try:
        encoder, ckpt = load_encoder(source, store=store, expect=expect, env=suite)
    except BadInput as err:
        raise BadInput(f"{err}{_env_settings_hint(source, store, s.channels)}") from None
    parent = ckpt.get("run_id")
    if parent is not None and store is not None and not store.list_runs(ids=[parent]):
        parent = None  # a checkpoint file from another store: its run id means nothing here
    return Representation("trained" if finetune else "frozen", ckpt.get("method") or "pretrained", encoder,
                          parent_run=parent, checkpoint=ckpt, env_options=options)


def _env_settings_hint(source, store, channels: int) -> str:
    """How to ask for the env an encoder of the suite's channels was trained on (its data was collected
    with `--set env.*`); empty when the channels differ too (another suite's encoder)."""
    from tarp_core.encoders import load_checkpoint

    spec = load_checkpoint(source, store)[0]["spec"]
    if spec.get("channels") != channels:
        return ""
    return (f"; to transfer to an env like its data, pass --set env.image_size={spec['image_size']} "
            f"--set env.frame_stack={spec['frame_stack']}")


def make_transfer_env(suite, task, seed, distractors, observation, episode_steps=None, options=None):
    """The target task's env; `episode_steps` (config "episode_steps") caps an episode's agent steps;
    `options` are make's observation settings (Representation.env_options)."""
    env = make(suite, task, seed=seed, distractors=distractors, observation=observation, **(options or {}))
    if episode_steps is not None:
        from gymnasium.wrappers import TimeLimit

        env = TimeLimit(env, max_episode_steps=int(episode_steps))
    return env


def episode_seed(seed: int, episode: int) -> int:
    """The reset seed of a training episode: a function of the run's seed and the episode's index."""
    return int(np.random.SeedSequence([int(seed), int(episode)]).generate_state(1)[0])


def encoder_seed(seed: int) -> int:
    """The seed a scratch encoder (and a member's SAC networks) are drawn from."""
    return int(np.random.SeedSequence([int(seed), 1]).generate_state(1)[0])


def _obs_digest(obs) -> str:
    return hashlib.sha256(np.ascontiguousarray(obs).tobytes()).hexdigest()[:16]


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
            return np.asarray(info["state"], np.float32)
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


def checkpoint_folder(root: Path, store, run_id: int) -> Path:
    """`transfer-<run id>-<store uid prefix>`: run ids restart in every store, folders must not."""
    uid = store_uid(store)
    return Path(root) / (f"transfer-{run_id}-{uid[:8]}" if uid else f"transfer-{run_id}")


def transfer(suite: str, task: str, source: str, config: Dict, seed: int = 0, finetune: bool = False,
             distractors: str = "images", store=None, progress: ProgressFn = no_progress, *,
             checkpoint_root: Path, imitation=None, device: str = "cpu",
             env_workers: bool = False) -> int:
    """One seed's transfer (see `transfer_seeds`); returns its run id."""
    return transfer_seeds(suite, task, source, config, [seed], finetune=finetune, distractors=distractors,
                          store=store, progress=progress, checkpoint_root=checkpoint_root, imitation=imitation,
                          device=device, env_workers=env_workers)[0]


def transfer_seeds(suite: str, task: str, source: str, config: Dict, seeds: Sequence[int], finetune: bool = False,
                   distractors: str = "images", store=None, progress: ProgressFn = no_progress, *,
                   checkpoint_root: Path, imitation=None, device: str = "cpu",
                   env_workers: Optional[bool] = None, resume: Optional[Dict[int, int]] = None) -> List[int]:
    """Train SAC on `task` with the representation named by `source`, one batch member per seed; returns
    the run ids in the order of `seeds`.

    The learning curves go to the store as metric "eval/return" at step = env steps. `imitation`
    (tarp_core.rl.sqil.SQILDemos) turns SAC into SQIL. `env_workers` puts each seed's envs in a worker
    process (default: when there are several seeds). `resume` maps seeds to the runs they continue
    (see `resume_transfer`).
    """
    if store is None:  # the run layer passes its store; no default store in the working directory
        raise TypeError("a transfer needs the experiment store")
    seeds = [int(s) for s in seeds]
    if len(set(seeds)) != len(seeds):
        raise BadInput(f"seeds must differ, got {seeds}")
    resume = dict(resume or {})
    s = get_suite(suite)
    s.check_task(task)
    torch_device = resolve_device(device)
    rep = resolve_representation(source, suite, finetune, store, config=config)
    if rep.kind == "trained" and rep.encoder is None:  # policy-transfer before its policy was pretrained
        raise BadInput(f"no completed policy-bc run in the store fits this SAC actor; pretrain one with `tarp pretrain "
                       f"--method policy-bc --env {suite} --set policy.hidden={config['sac.hidden']} --set "
                       f"policy.layers={config['sac.layers']}`")
    if imitation is not None:
        if rep.actor is not None:
            raise BadInput("SQIL learns its own policy; policy-transfer (a pretrained SAC actor) is for --algo sac")
        imitation.prepare(store, suite, task, rep.env_options)  # read, check, register them before any run starts
    observation = "state" if rep.kind == "oracle" else "pixels"
    episode_steps = config.get("episode_steps")
    repeat = rep.env_options["action_repeat"]
    config = dict(config, encoder=str(source), finetune=bool(finetune) or rep.actor is not None,
                  distractors=distractors, representation=rep.kind, action_repeat=repeat, algo="sac")
    config.update(imitation.config if imitation is not None else {})  # algo "sqil", its demos
    config.update(describe_device(torch_device), threads=torch.get_num_threads(), seed_batch=len(seeds))

    specs = [EnvSpec(suite, task, seed, distractors, observation, episode_steps, rep.env_options) for seed in seeds]
    eval_steps = config.get("eval_episode_steps") or episode_steps
    eval_specs = [EnvSpec(suite, task, seed + 10_000, distractors, observation, eval_steps, rep.env_options)
                  for seed in seeds]
    gpu = torch_device.index or 0 if torch_device.type == "cuda" else None
    with MemberEnvs(specs, eval_specs, workers=len(seeds) > 1 if env_workers is None else env_workers,
                    gpu=gpu) as envs:
        first = envs.reset({m: episode_seed(seed, 0) for m, seed in enumerate(seeds)})
        state_dim = first[0][1]["state"].shape[0]
        has_success = "success" in first[0][1]
        obs_space, action_space = envs.spaces()
        agent = _Agent(rep, action_space, state_dim, torch_device)
        if imitation is not None:
            imitation.attach(agent)  # demo transitions in the agent's representation (encoded once)
        sac = _build_sac(rep, agent, config, seeds, obs_space, action_space, torch_device)
        dataset_ids = imitation.dataset_ids if imitation is not None else ()
        members = _open_members(store, rep, config, seeds, resume, dataset_ids, suite, task, checkpoint_root,
                                obs_space, action_space, state_dim, rep.env_options["frame_stack"], torch_device)
        try:
            clock = _restore(members, sac, envs, agent, rep, config)
            _train(members, sac, envs, agent, rep, config, clock, repeat, has_success, imitation, progress, task)
            for m, member in enumerate(members):
                _finish(member, sac, m, config)
        except BaseException as exc:
            for member in members:
                if member.run.status == "running":
                    member.run.__exit__(type(exc), exc, exc.__traceback__)
            raise
    return [member.run.id for member in members]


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
                own[name].data[:] = value[:1].to(device)
    return sac


def _open_members(store, rep, config, seeds, resume, dataset_ids, suite, task, root, obs_space, action_space, state_dim,
                  frame_stack, device) -> List[_Member]:
    """Each seed's run (new, or the run it resumes) and its empty replay buffer."""
    capacity, action_dim = int(config["sac.buffer_size"]), action_space.shape[0]
    members = []
    try:
        for seed in seeds:
            if seed in resume:
                run = store.resume_run(resume[seed], config={k: config[k] for k in RUNTIME_KEYS if k in config})
            else:
                run = store.start_run(kind="transfer", method=rep.label, suite=suite, task=task, seed=seed,
                                      config=config, parent_id=rep.parent_run)
                for dataset_id in dataset_ids:
                    run.use_dataset(dataset_id)
            if rep.kind == "trained":
                c, h, w = obs_space.shape
                replay = FrameReplay(capacity, (c // frame_stack, h, w), frame_stack, action_dim, device=device)
            else:
                dim = state_dim if rep.kind == "oracle" else rep.encoder.latent
                replay = FeatureReplay(capacity, 1, dim, action_dim, device=device)
            members.append(_Member(seed, run, np.random.default_rng(seed), replay,
                                   checkpoint_folder(root, store, run.id), resumed=seed in resume))
    except BaseException as exc:
        for member in members:
            member.run.__exit__(type(exc), exc, exc.__traceback__)
        raise
    return members


def _identity(member: _Member) -> Dict:
    return identity(member.run.store, member.run.id, member.run.config)  # runtime keys do not enter it


def load_resume_state(path: Path) -> Dict:
    """A transfer's resume checkpoint, or BadInput in one line when it is unreadable or truncated."""
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # noqa: BLE001 - torch raises several kinds for a damaged file
        raise BadInput(f"{path} is not a readable transfer checkpoint ({type(exc).__name__}: "
                       f"{str(exc).splitlines()[0] if str(exc) else 'truncated?'})") from None
    if not isinstance(state, dict) or state.get("format") != FORMAT or "sac" not in state:
        raise BadInput(f"{path} is not a transfer checkpoint of this tarp (format {FORMAT})")
    return state


def _restore(members, sac, envs, agent, rep, config) -> _Progress:
    """Start every member at step 0, or load each resumed member's checkpoint and rebuild its env."""
    saved = {}
    for m, member in enumerate(members):
        path = member.folder / RESUME_FILE
        if member.resumed and path.exists():
            state = load_resume_state(path)
            check_identity(state.get(IDENTITY_KEY), _identity(member), path)
            saved[m] = state
    steps = {state["env_steps"] for state in saved.values()}
    if len(steps) > 1 or (saved and len(saved) != len(members)):
        raise BadInput("the seeds of one batch must resume from the same step: resume them one at a time")
    for member in members:
        if not member.resumed and member.folder.exists() and any(member.folder.iterdir()):
            raise BadInput(f"{member.folder} holds another run's files; move it aside or use another folder")
    if not saved:
        for member in members:
            if member.resumed:
                member.run.truncate_metrics(-1)  # killed before its first checkpoint: it starts again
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
        if _obs_digest(obs) != saved[m]["obs_digest"]:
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


def _evaluate(members, sac, envs, agent, config, env_steps, has_success) -> None:
    episodes = int(config["eval_episodes"])

    def act(current):
        xs = {m: agent.observe(obs, info) for m, (obs, info) in current.items()}
        actions = _act(sac, members, xs, True, agent.device)
        return {m: agent.scale(actions[m]) for m in current}

    seeds = {m: member.seed * 1000 + env_steps for m, member in enumerate(members)}
    results = lockstep_episodes(envs, act, list(range(len(members))), episodes, seeds, EVAL)
    for m, member in enumerate(members):
        returns = [r for r, _ in results[m]]
        values = {"eval/return": float(np.mean(returns))}
        if has_success:
            values["eval/success"] = float(np.mean([ok for _, ok in results[m]]))
        member.run.log(env_steps, values)
        member.last_eval = values["eval/return"]


def _sample(members, imitation, batch: int):
    """One update batch per member, stacked on the member axis: (obs, action, reward, not_done, next_obs)."""
    parts = []
    for member in members:
        if imitation is None:
            parts.append(member.replay.sample(batch, member.rng))
        else:  # SQIL: demos (reward 1) and the agent's own steps (reward 0)
            parts.append(imitation.sample(member.replay, batch, member.rng))
    return tuple(torch.cat(column, dim=0) for column in zip(*parts))


def _train(members, sac, envs, agent, rep, config, clock, repeat, has_success, imitation, progress, task):
    total = int(config["steps"])
    initial, eval_every = int(config["sac.initial_steps"]), int(config["eval_every"])
    checkpoint_every = int(config.get("checkpoint_every") or eval_every)
    batch, update_every = int(config["sac.batch_size"]), int(config["sac.update_every"])
    gamma, algo = float(config["sac.gamma"]), config["algo"]
    log_every = int(config.get("log_every", 500))
    device = agent.device
    label = f"transfer {rep.label}{'' if algo == 'sac' else ' ' + algo} {task} seed" + \
        ("s " + ",".join(str(m.seed) for m in members) if len(members) > 1 else f" {members[0].seed}")
    if clock.env_steps == 0:
        _evaluate(members, sac, envs, agent, config, 0, has_success)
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
            o, a, r, not_done, o2 = _sample(members, imitation, batch)  # while the envs step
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
        if clock.env_steps % eval_every < repeat:
            _evaluate(members, sac, envs, agent, config, clock.env_steps, has_success)
        if clock.env_steps % checkpoint_every < repeat and clock.env_steps < total:
            for m, member in enumerate(members):
                _save_resume(member, sac, m, clock)
        rate = (clock.env_steps - start_steps) * len(members) / max(time.time() - started, 1e-9)
        progress(label, clock.env_steps, total, ret=float(np.mean([m.last_eval for m in members])), sps=rate)
    if total % eval_every >= repeat:
        _evaluate(members, sac, envs, agent, config, clock.env_steps, has_success)


def _save_resume(member: _Member, sac: SAC, m: int, clock: _Progress) -> None:
    """Everything member m needs to continue, written atomically (metrics flushed first)."""
    member.run.flush()
    atomic_save({"format": FORMAT, IDENTITY_KEY: _identity(member), "env_steps": clock.env_steps,
                 "agent_steps": clock.agent_steps, "sac": sac.member_state(m), "replay": member.replay.state_dict(),
                 "rng": member.rng.bit_generator.state, "episode": member.episode,
                 "episode_return": member.episode_return, "episode_actions": list(member.episode_actions),
                 "obs_digest": _obs_digest(member.obs), "last_eval": member.last_eval},
                member.folder / RESUME_FILE)


def _finish(member: _Member, sac: SAC, m: int, config: Dict) -> None:
    """The trained agent (a one-member SAC's weights) as the run's checkpoint; the resume state goes."""
    path = atomic_save({"sac": sac.member_state(m)["weights"], "config": dict(member.run.config),
                        IDENTITY_KEY: _identity(member)}, member.folder / AGENT_FILE)
    member.run.set_checkpoint(str(path))
    member.run.add_artifact("checkpoint", str(path))
    (member.folder / RESUME_FILE).unlink(missing_ok=True)
    member.run.finish("completed")


def resume_transfer(run_ids: Sequence[int], store, progress: ProgressFn = no_progress, *,
                    checkpoint_root: Path, device: str = "cpu",
                    env_workers: Optional[bool] = None) -> List[int]:
    """Continue killed or interrupted transfer runs from their last checkpoints, in the same runs.

    Runs of one (suite, task, representation, config) that stopped at the same step continue
    together as one batch; a run without a checkpoint starts again from step 0 (its rows are
    dropped first). Everything is checked before any run is touched: unknown, completed or live
    runs, PPO runs, and damaged or foreign checkpoints are refused in one line.
    """
    groups: Dict[tuple, Dict[int, int]] = {}
    plans = {}
    for run_id in run_ids:
        run = store.get_run(int(run_id))
        if run.kind != "transfer":
            raise BadInput(f"run {run.id} is a {run.kind} run, not a transfer")
        if run.status not in ("interrupted", "failed", "abandoned"):
            raise BadInput(f"run {run.id} is {run.status}; only interrupted, failed or abandoned transfers resume")
        config = dict(run.config)
        if config.get("algo") not in ("sac", "sqil"):
            raise BadInput(f"run {run.id} is a {config.get('algo')} transfer; only SAC and SQIL transfers resume")
        path = checkpoint_folder(checkpoint_root, store, run.id) / RESUME_FILE
        step = 0
        if path.exists():
            state = load_resume_state(path)
            check_identity(state.get(IDENTITY_KEY), identity(store, run.id, config), path)
            step = int(state["env_steps"])
        source = str(config["encoder"])
        if source.startswith("policy-transfer") and run.parent_id is not None:
            source = f"policy-transfer:{run.parent_id}"
        elif run.parent_id is not None and not Path(source).exists():
            source = str(run.parent_id)
        shared = {k: v for k, v in config.items() if k not in RUNTIME_KEYS}
        key = (run.suite, run.task, source, json.dumps(shared, sort_keys=True, default=str), step)
        groups.setdefault(key, {})[int(run.seed)] = run.id
        plans[key] = (run.suite, run.task, source, config)
    done = []
    for key, seeds in groups.items():
        suite, task, source, config = plans[key]
        imitation = None
        if config.get("algo") == "sqil":
            from tarp_core.rl.sqil import SQILDemos

            imitation = SQILDemos(config["demos"], config)
        finetune = bool(config.get("finetune")) and not source.startswith("policy-transfer")
        done += transfer_seeds(suite, task, source, config, sorted(seeds), finetune=finetune,
                               distractors=config.get("distractors", "images"), store=store, progress=progress,
                               checkpoint_root=checkpoint_root, imitation=imitation, device=device,
                               env_workers=env_workers, resume=seeds)
    return done

