"""Downstream transfer with PPO, for suites with discrete actions (ViZDoom): transfer.transfer()'s twin.

The representation is resolved the same way (tarp_core.rl.transfer.resolve_representation):
a pretrained encoder, frozen (each observation encoded once, when it is collected; the
rollout holds 256-d features) or finetuned by the PPO loss (`finetune=True`), `scratch`
(the same encoder, randomly initialised and trained by the PPO loss), or `oracle` (the env's
info["state"]; the paper has no Doom oracle, it is here because it costs nothing). Step
counts are environment steps (agent steps x action repeat); the learning curve goes to the
store as metric "eval/return" at env steps 0, eval_every, 2 eval_every, ..., steps, in a run
of kind "transfer", and the agent is saved as checkpoints/transfer-<run id>/agent.pt.
"""

import time
from pathlib import Path
from typing import Dict, Union

import numpy as np
import torch

from tarp_core.envs import get_suite
from tarp_core.errors import BadInput
from tarp_core.progress import ProgressFn, no_progress
from tarp_core.rl.evaluate import evaluate_policy
from tarp_core.rl.ppo import PPO, Rollout, train
from tarp_core.rl.transfer import Representation, checkpoint_folder, make_transfer_env, resolve_representation

KINDS = ("oracle", "frozen", "trained")


class _Agent:
    """PPO with its representation: what the policy reads and what a rollout stores."""

    def __init__(self, rep: Representation, env, state_dim: int, config: Dict):
        self.rep = rep
        n = int(env.action_space.n)
        size = int(config["ppo.buffer_size"])
        if rep.kind == "oracle":
            self.ppo = PPO(state_dim, n, config)
            self.rollout = Rollout(size, (state_dim,), np.float32)
        elif rep.kind == "frozen":
            rep.encoder.requires_grad_(False).eval()
            self.ppo = PPO(rep.encoder.latent, n, config)
            self.rollout = Rollout(size, (rep.encoder.latent,), np.float32)
        else:
            self.ppo = PPO(rep.encoder.latent, n, config, encoder=rep.encoder)
            self.rollout = Rollout(size, env.observation_space.shape, np.uint8)
        self.deterministic_eval = bool(config["ppo.deterministic_eval"])

    @torch.no_grad()
    def observe(self, obs, info):
        """The policy's input: the state, frozen features, or the raw uint8 stack."""
        if self.rep.kind == "oracle":
            return np.asarray(info["state"], np.float32)
        if self.rep.kind == "frozen":
            return self.rep.encoder(torch.from_numpy(obs).unsqueeze(0))[0].numpy()
        return obs

    def eval_policy(self, seed: int):
        generator = torch.Generator().manual_seed(int(seed))  # sampled evaluation stays reproducible
        return lambda obs, info: self.ppo.act(self.observe(obs, info), deterministic=self.deterministic_eval,
                                              generator=generator)[0]


def ppo_transfer(suite: str, task: str, source: Union[str, Representation], config: Dict, seed: int = 0,
                 finetune: bool = False, distractors: str = "none", store=None,
                 progress: ProgressFn = no_progress, *, checkpoint_root: Path, device: str = "cpu"):
    """Train PPO on `task` with the representation named by `source` (or already resolved); returns the run id.

    `config` is tarp_core.config.ppo_config(...). The learning curve goes to the store as
    metric "eval/return" at step = env steps. PPO runs on the CPU (`device` auto means cpu here; an
    explicit cuda is refused).
    """
    from tarp_core.devices import describe_device, resolve_device

    import gymnasium as gym

    if store is None:  # the run layer passes its store; no default store in the working directory
        raise TypeError("a transfer needs the experiment store")
    s = get_suite(suite)
    s.check_task(task)
    from tarp_core.rl.policy_transfer import is_policy_transfer

    if isinstance(source, str) and is_policy_transfer(source):
        raise BadInput("policy-transfer finetunes a pretrained SAC actor (continuous actions); PPO transfer takes "
                       "an encoder (frozen or --finetune), scratch or oracle")
    if resolve_device(device).type != "cpu" and str(device) != "auto":
        raise BadInput(f"PPO transfers (discrete actions) run on the CPU in this version; --device {device} "
                       "is for SAC and SQIL transfers")
    torch.manual_seed(seed)  # a scratch encoder is drawn when the representation is resolved
    rep = source if isinstance(source, Representation) else resolve_representation(str(source), suite, finetune,
                                                                                    store, config=config)
    if getattr(rep, "actor", None) is not None:
        raise BadInput("PPO transfer cannot start from a pretrained SAC actor (policy-transfer)")
    if rep.kind not in KINDS:
        raise BadInput(f"PPO transfer cannot use a {rep.kind!r} representation ({rep.label}); "
                       f"accepted: an encoder (frozen or --finetune), scratch or oracle")
    torch.manual_seed(seed)
    observation = "state" if rep.kind == "oracle" else "pixels"
    episode_steps = config.get("episode_steps")
    env = make_transfer_env(suite, task, seed, distractors, observation, episode_steps, rep.env_options)
    eval_env = make_transfer_env(suite, task, seed + 10_000, distractors, observation, episode_steps, rep.env_options)
    try:
        if not isinstance(env.action_space, gym.spaces.Discrete):
            raise BadInput(f"PPO transfer needs discrete actions, but {suite} has {env.action_space}; "
                           f"use SAC transfer (tarp_core.rl.transfer) for continuous actions")
        repeat = rep.env_options["action_repeat"]
        source_name = source if isinstance(source, str) else rep.label
        config = dict(config, encoder=str(source_name), finetune=bool(finetune), distractors=distractors,
                      representation=rep.kind, action_repeat=repeat, learner="ppo", algo="ppo",
                      threads=torch.get_num_threads(), **describe_device(torch.device("cpu")))
        first_info = env.reset(seed=seed)[1]
        state_dim = first_info["state"].shape[0]
        agent = _Agent(rep, env, state_dim, config)
        total, eval_every = int(config["steps"]), int(config["eval_every"])
        episodes = int(config["eval_episodes"])

        with store.run(kind="transfer", method=rep.label, suite=suite, task=task, seed=seed, config=config,
                       parent_id=rep.parent_run) as run:
            last_eval = None
            started = time.time()

            def evaluate(env_steps):
                nonlocal last_eval
                eval_seed = seed * 1000 + env_steps
                result = evaluate_policy(eval_env, agent.eval_policy(eval_seed), episodes, seed=eval_seed,
                                         has_success="success" in first_info)
                run.log(env_steps, {f"eval/{k}": v for k, v in result.items()})  # eval/return, eval/success
                last_eval = result["return"]

            def on_step(env_steps):
                if env_steps % eval_every < repeat:
                    evaluate(env_steps)
                progress(f"transfer {rep.label} {task} seed {seed}", env_steps, total, ret=last_eval,
                         sps=env_steps / max(time.time() - started, 1e-9))

            evaluate(0)
            env_steps = train(env, agent.ppo, agent.observe, total, agent.rollout, seed=seed, action_repeat=repeat,
                              on_step=on_step, log=run.log)
            if total % eval_every >= repeat:
                evaluate(env_steps)
            out = checkpoint_folder(checkpoint_root, store, run.id)
            out.mkdir(parents=True, exist_ok=True)
            torch.save({"ppo": agent.ppo.state_dict(), "config": config}, out / "agent.pt")
            run.set_checkpoint(str(out / "agent.pt"))
            run.add_artifact("checkpoint", str(out / "agent.pt"))
            return run.id
    finally:
        env.close()
        eval_env.close()
