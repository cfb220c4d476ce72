"""Downstream transfer: SAC (or SQIL, tarp_core.rl.sqil) on a target task with a pretrained, scratch or
oracle representation.

Every step count here is in environment steps (agent steps x action repeat), the x
axis of the learning curves. With a frozen encoder each observation is encoded once
when it is collected and the replay buffer holds 256-d features, not images.
"""

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, Optional

import numpy as np
import torch

from tarp_core.envs import get_suite, make
from tarp_core.errors import BadInput
from tarp_core.progress import ProgressFn, no_progress
from tarp_core.rl.evaluate import evaluate_policy
from tarp_core.rl.replay import FeatureReplay, FrameReplay
from tarp_core.rl.sac import SAC

BASELINES = ("scratch", "oracle", "policy-transfer")


@dataclass
class Representation:
    """What the agent sees: `kind` is oracle | frozen | trained (finetune or scratch)."""

    kind: str
    label: str                     # the method name reports group by
    encoder: Optional[torch.nn.Module] = None
    parent_run: Optional[int] = None
    checkpoint: Optional[Dict] = None
    actor: Optional[Dict] = None   # policy-transfer: the pretrained SAC actor's weights


def resolve_representation(source: str, suite: str, finetune: bool, store=None, config: Optional[Dict] = None,
                           pretrain_missing: bool = True, progress: ProgressFn = no_progress) -> Representation:
    """`scratch`, `oracle`, `policy-transfer[:<run id>]`, a pretrain run id or an encoder checkpoint path.

    policy-transfer needs the SAC `config` (its actor must fit the pretrained policy) and the
    store; it pretrains the policy when the store has none and `pretrain_missing` allows it
    (otherwise its representation has no encoder yet: a check, not a result).
    """
    from tarp_core.encoders import load_encoder
    from tarp_core.nets import ConvEncoder
    from tarp_core.rl import policy_transfer

    s = get_suite(suite)
    expect = {"image_size": s.image_size, "channels": s.channels, "frame_stack": s.frame_stack}
    if policy_transfer.is_policy_transfer(source):
        if store is None or config is None:
            raise BadInput("policy-transfer needs the experiment store and the SAC config")
        run_id = policy_transfer.policy_run(source, suite, config, store, pretrain_missing, progress,
                                            threads=torch.get_num_threads())
        if run_id is None:
            return Representation("trained", policy_transfer.NAME)
        encoder, ckpt, actor = policy_transfer.load_policy(run_id, store, expect, suite)
        return Representation("trained", policy_transfer.NAME, encoder, parent_run=run_id, checkpoint=ckpt,
                              actor=actor)
    if source == "oracle":
        if finetune:
            raise BadInput("--finetune needs an encoder; the oracle baseline learns from the true state")
        return Representation("oracle", "oracle")
    if source == "scratch":
        encoder = ConvEncoder(image_size=s.image_size, in_channels=s.channels * s.frame_stack,
                              frame_stack=s.frame_stack)
        return Representation("trained", "scratch", encoder)
    encoder, ckpt = load_encoder(source, store=store, expect=expect, env=suite)
    parent = ckpt.get("run_id")
    if parent is not None and store is not None and not store.list_runs(ids=[parent]):
        parent = None  # a checkpoint file from another store: its run id means nothing here
    return Representation("trained" if finetune else "frozen", ckpt.get("method") or "pretrained", encoder,
                          parent_run=parent, checkpoint=ckpt)


class _Agent:
    """Couples SAC with its representation: what to store, how to act."""

    def __init__(self, rep: Representation, env, state_dim: int, frame_stack: int, config: Dict):
        self.rep, self.state_dim = rep, state_dim
        action_dim = env.action_space.shape[0]
        capacity = int(config["sac.buffer_size"])
        self.low, self.high = env.action_space.low, env.action_space.high
        if rep.kind == "oracle":
            self.sac = SAC(state_dim, action_dim, config)
            self.replay = FeatureReplay(capacity, 1, state_dim, action_dim)
        elif rep.kind == "frozen":
            rep.encoder.requires_grad_(False).eval()
            self.sac = SAC(rep.encoder.latent, action_dim, config)
            self.replay = FeatureReplay(capacity, 1, rep.encoder.latent, action_dim)
        else:
            self.sac = SAC(rep.encoder.latent, action_dim, config, encoder=rep.encoder, train_encoder=True)
            if rep.actor is not None:
                if not (np.all(self.low == -1.0) and np.all(self.high == 1.0)):
                    raise BadInput("policy-transfer needs actions in [-1, 1] (the pretrained policy's tanh range)")
                self.sac.actor.net.load_state_dict(rep.actor)
            c, h, w = env.observation_space.shape
            self.replay = FrameReplay(capacity, (c // frame_stack, h, w), frame_stack, action_dim)

    @torch.no_grad()
    def observe(self, obs, info):
        """The vector stored and acted on: state, frozen features, or the raw uint8 stack."""
        if self.rep.kind == "oracle":
            return np.asarray(info["state"], np.float32)
        if self.rep.kind == "frozen":
            return self.rep.encoder(torch.from_numpy(obs).unsqueeze(0))[0].numpy()
        return obs

    def act(self, x, deterministic=False):
        action = self.sac.act(torch.as_tensor(x).unsqueeze(0), deterministic=deterministic)[0].numpy()
        return self.low + (action + 1.0) * 0.5 * (self.high - self.low)  # [-1, 1] -> env bounds

    def normalise(self, action):
        return 2.0 * (action - self.low) / (self.high - self.low) - 1.0

    def start_episode(self, obs):
        if isinstance(self.replay, FrameReplay):
            self.replay.start_episode(obs[-obs.shape[0] // self.replay.frame_stack:])

    def store(self, x, action, reward, terminated, next_x, next_obs):
        if isinstance(self.replay, FrameReplay):
            self.replay.add(action, reward, terminated, next_obs[-next_obs.shape[0] // self.replay.frame_stack:])
        else:
            self.replay.add(x[None], action[None], np.array([reward]), np.array([terminated]), next_x[None])

    def eval_policy(self):
        return lambda obs, info: self.act(self.observe(obs, info), deterministic=True)


def make_transfer_env(suite, task, seed, distractors, observation, episode_steps=None):
    """The target task's env; `episode_steps` (config "episode_steps") caps an episode's agent steps."""
    env = make(suite, task, seed=seed, distractors=distractors, observation=observation)
    if episode_steps is not None:
        from gymnasium.wrappers import TimeLimit

        env = TimeLimit(env, max_episode_steps=int(episode_steps))
    return env


def transfer(suite: str, task: str, source: str, config: Dict, seed: int = 0, finetune: bool = False,
             distractors: str = "images", store=None, progress: ProgressFn = no_progress,
             checkpoint_root: Path = Path("checkpoints"), imitation=None):
    """Train SAC on `task` with the representation named by `source`; returns the run's id.

    The learning curve goes to the store as metric "eval/return" at step = env steps.
    `imitation` (tarp_core.rl.sqil.SQILDemos) turns SAC into SQIL: it reads its demo files, adds
    its entries to the run's config (algo "sqil"), fills its demonstration buffer in the agent's
    representation, records its datasets in the run and forms every update batch from demos and
    agent replay.
    """
    from tarp_core.store import Store

    store = store or Store()
    s = get_suite(suite)
    s.check_task(task)
    rep = resolve_representation(source, suite, finetune, store, config=config, progress=progress)
    if imitation is not None:
        if rep.actor is not None:
            raise BadInput("SQIL learns its own policy; policy-transfer (a pretrained SAC actor) is for --algo sac")
        imitation.prepare(store, suite, task)  # read, check and register the demos before any run starts
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    observation = "state" if rep.kind == "oracle" else "pixels"
    episode_steps = config.get("episode_steps")
    env = make_transfer_env(suite, task, seed, distractors, observation, episode_steps)
    eval_env = make_transfer_env(suite, task, seed + 10_000, distractors, observation, episode_steps)
    repeat = s.action_repeat
    config = dict(config, encoder=str(source), finetune=bool(finetune) or rep.actor is not None,
                  distractors=distractors, representation=rep.kind, action_repeat=repeat, algo="sac")
    config.update(imitation.config if imitation is not None else {})  # algo "sqil", its demos
    first_info = env.reset(seed=seed)[1]
    state_dim = first_info["state"].shape[0]
    agent = _Agent(rep, env, state_dim, s.frame_stack, config)
    if imitation is not None:
        imitation.attach(agent)  # demo transitions in the agent's representation (encoded once)
    total = int(config["steps"])
    initial, eval_every = int(config["sac.initial_steps"]), int(config["eval_every"])
    batch, update_every = int(config["sac.batch_size"]), int(config["sac.update_every"])
    gamma, episodes = float(config["sac.gamma"]), int(config["eval_episodes"])

    algo = config["algo"]
    with store.run(kind="transfer", method=rep.label, suite=suite, task=task, seed=seed, config=config,
                   parent_id=rep.parent_run) as run:
        for dataset_id in (imitation.dataset_ids if imitation is not None else ()):
            run.use_dataset(dataset_id)

        def evaluate(env_steps):
            result = evaluate_policy(eval_env, agent.eval_policy(), episodes, seed=seed * 1000 + env_steps,
                                     has_success="success" in first_info)
            run.log(env_steps, {f"eval/{k}": v for k, v in result.items()})  # eval/return, eval/success
            return result["return"]

        last_eval = evaluate(0)
        obs, info = env.reset(seed=seed)
        x = agent.observe(obs, info)
        agent.start_episode(obs)
        episode_return, env_steps, agent_steps, started = 0.0, 0, 0, time.time()
        while env_steps < total:
            if env_steps < initial and rep.actor is None:  # a pretrained policy acts from the start
                action = env.action_space.sample()
            else:
                action = agent.act(x)
            next_obs, reward, terminated, truncated, next_info = env.step(action)
            next_x = agent.observe(next_obs, next_info)
            agent.store(x, agent.normalise(np.asarray(action, np.float32)), reward, terminated, next_x, next_obs)
            episode_return += reward
            agent_steps += 1
            env_steps += repeat
            if terminated or truncated:
                run.log(env_steps, {"train/return": episode_return})
                episode_return = 0.0
                obs, info = env.reset()
                x = agent.observe(obs, info)
                agent.start_episode(obs)
            else:
                obs, x = next_obs, next_x
            if env_steps >= initial and agent_steps % update_every == 0:
                if imitation is None:
                    o, a, r, not_done, o2 = agent.replay.sample(batch, rng)
                else:  # SQIL: demos (reward 1) and the agent's own steps (reward 0)
                    o, a, r, not_done, o2 = imitation.sample(agent.replay, batch, rng)
                metrics = agent.sac.update(o, a, r, gamma * not_done, o2)
                if agent_steps % 500 == 0:
                    run.log(env_steps, {f"{algo}/{k}": float(v) for k, v in metrics.items()})
            if env_steps % eval_every < repeat:
                last_eval = evaluate(env_steps)
            progress(f"transfer {rep.label}{'' if algo == 'sac' else ' ' + algo} {task} seed {seed}", env_steps, total,
                     ret=last_eval, sps=env_steps / max(time.time() - started, 1e-9))
        if total % eval_every >= repeat:
            evaluate(env_steps)
        out = Path(checkpoint_root) / f"transfer-{run.id}"
        out.mkdir(parents=True, exist_ok=True)
        torch.save({"sac": agent.sac.state_dict(), "config": config}, out / "agent.pt")
        run.set_checkpoint(str(out / "agent.pt"))
        run.add_artifact("checkpoint", str(out / "agent.pt"))
        return run.id
