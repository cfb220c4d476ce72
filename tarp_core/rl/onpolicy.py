"""Downstream transfer with PPO, for suites with discrete actions (ViZDoom): SACTransfer's twin
(tarp_core.rl.offpolicy), one seed at a time.

The representation is resolved by the run layer (tarp_core.runs.transfer.representation): a pretrained
encoder, frozen (each observation encoded once, when it is collected; the rollout holds 256-d
features) or finetuned by the PPO loss (`finetune=True`), `scratch` (the same encoder, randomly
initialised and trained by the PPO loss), policy-transfer (a policy-bc run's encoder and categorical
policy, both trained further by the PPO loss; the value head starts from scratch), or `oracle` (the env's
info["state"], over the suite's state scale; the paper has no Doom oracle, it is here because it costs
nothing). Step counts are environment steps (agent steps
x action repeat); the learning curve goes to the run as metric "eval/return" at env steps 0,
eval_every, 2 eval_every, ..., steps, and the agent is saved as agent.pt in the run's folder.
A run is resumable as SAC's are (tarp_core.rl.offpolicy): at every `checkpoint_every` env steps (default:
each evaluation) the loop's whole state goes to resume.pt in that folder (tarp_core.rl.resume_state); a
resumed run drops its rows after it, replays the unfinished episode's actions from its seeded reset and
continues, its rows equal to an uninterrupted run's (tests/test_ppo_resume.py).
The run layer (tarp_core.runs.transfer.learners) builds the envs and opens and ends the run:

    learner = PPOTransfer(rep, env, eval_env, config, seed)    # before the run opens
    agent_file = learner.train(run, folder, task=task, progress=progress, resumed=False)
"""

import time
from pathlib import Path
from typing import Dict

import numpy as np
import torch

from tarp_core.checkpoint_identity import IDENTITY_KEY, run_identity
from tarp_core.config import PPOArgs, TransferArgs
from tarp_core.encoders import atomic_save
from tarp_core.errors import BadInput
from tarp_core.progress import ProgressFn, no_progress
from tarp_core.rl.evaluate import evaluate_policy
from tarp_core.rl.ppo import PPO, Loop, Rollout
from tarp_core.rl.representation import Representation
from tarp_core.rl.resume_state import AGENT_FILE, FORMAT, RESUME_FILE, refuse_foreign_files, saved_state

KINDS = ("oracle", "frozen", "trained")


class _Agent:
    """PPO with its representation: what the policy reads and what a rollout stores."""

    def __init__(self, rep: Representation, env, state_dim: int, config: Dict):
        self.rep = rep
        n = int(env.action_space.n)
        args = PPOArgs.of(config)
        size = args.buffer_size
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
        if rep.actor is not None:  # policy-transfer: PPO's policy starts as the pretrained one
            _load_policy(self.ppo.policy, rep.actor, rep.parent_run)
        self.deterministic_eval = args.deterministic_eval

    @torch.no_grad()
    def observe(self, obs, info):
        """The policy's input: the state, frozen features, or the raw uint8 stack."""
        if self.rep.kind == "oracle":
            return self.rep.state(info["state"])
        if self.rep.kind == "frozen":
            return self.rep.encoder(torch.from_numpy(obs).unsqueeze(0))[0].numpy()
        return obs

    def eval_policy(self, seed: int):
        generator = torch.Generator().manual_seed(int(seed))  # sampled evaluation stays reproducible
        return lambda obs, info: self.ppo.act(self.observe(obs, info), deterministic=self.deterministic_eval,
                                              generator=generator)[0]


def _load_policy(policy: torch.nn.Module, actor: Dict, run_id) -> None:
    """Copy a policy-bc run's categorical policy into PPO's; BadInput naming the first part that does not fit."""
    own = policy.state_dict()
    for name in own:
        value = actor.get(name)
        if value is None or tuple(value.shape) != tuple(own[name].shape):
            raise BadInput(f"the policy of run {run_id} does not fit this PPO policy: its {name} is "
                           f"{'missing' if value is None else tuple(value.shape)}, PPO's {tuple(own[name].shape)} "
                           f"(was its data of another action count than the env's, or its policy.hidden or "
                           f"policy.layers not ppo.hidden and ppo.layers?)")
    policy.load_state_dict({name: actor[name] for name in own})


class PPOTransfer:
    """PPO with representation `rep` on one seed's `env` (and `eval_env`, for the evaluations), both built
    with `rep.env_options`; `config` is the run's whole config (tarp_core.config.ppo_config(...) and what
    the run records beside it). Making it seeds torch with `seed`, resets the env and builds the agent."""

    def __init__(self, rep: Representation, env, eval_env, config: Dict, seed: int):
        self.rep, self.env, self.eval_env, self.config, self.seed = rep, env, eval_env, config, int(seed)
        torch.manual_seed(seed)
        self.first_info = env.reset(seed=seed)[1]
        state_dim = self.first_info["state"].shape[0]
        self.agent = _Agent(rep, env, state_dim, config)

    def train(self, run, folder: Path, *, task: str, progress: ProgressFn = no_progress, resumed: bool = False) -> Path:
        """Train, logging to the opened `run` (tarp_core.store.ActiveRun); returns the agent file written
        in `folder`, where the resume state is kept meanwhile. A `resumed` run (reopened) continues from
        that state when there is one (its rows after it dropped), else starts again at step 0 (its rows
        dropped). The run is the caller's to end."""
        config, agent, seed, rep = self.config, self.agent, self.seed, self.rep
        repeat = rep.env_options["action_repeat"]
        loop_args = TransferArgs.of(config)
        total, eval_every, episodes = loop_args.steps, loop_args.eval_every, loop_args.eval_episodes
        folder, identity = Path(folder), run_identity(run, run.config)
        loop = Loop(self.env, agent.ppo, agent.observe, agent.rollout, seed=seed, action_repeat=repeat)
        last_eval = self._restore(loop, run, folder, identity, resumed)
        first_step, started = loop.env_steps, time.time()

        def evaluate(env_steps):
            nonlocal last_eval
            eval_seed = seed * 1000 + env_steps
            result = evaluate_policy(self.eval_env, agent.eval_policy(eval_seed), episodes, seed=eval_seed,
                                     has_success="success" in self.first_info)
            run.log(env_steps, {f"eval/{k}": v for k, v in result.items()})  # eval/return, return_std, success
            last_eval = result["return"]

        def on_step(env_steps):
            if env_steps % eval_every < repeat:
                evaluate(env_steps)
            progress(f"transfer {rep.label} {task} seed {seed}", env_steps, total, ret=last_eval,
                     sps=(env_steps - first_step) / max(time.time() - started, 1e-9))

        def save(state):
            run.flush()  # the rows up to the checkpoint are in the store before it is
            atomic_save({"format": FORMAT, IDENTITY_KEY: identity, "env_steps": state["env_steps"], "ppo": state,
                         "last_eval": last_eval}, folder / RESUME_FILE)

        if loop.env_steps == 0:
            evaluate(0)
        env_steps = loop.run(total, on_step, run.log, checkpoint=save,
                             checkpoint_every=loop_args.checkpoint_every or eval_every)
        if total % eval_every >= repeat:
            evaluate(env_steps)
        return atomic_save({"ppo": agent.ppo.state_dict(), "config": config, IDENTITY_KEY: identity},
                           folder / AGENT_FILE)

    @staticmethod
    def _restore(loop: Loop, run, folder: Path, identity: Dict, resumed: bool):
        """Load a resumed run's checkpoint into `loop` (its rows after it dropped); returns the last
        evaluated return it recorded (None when it starts at step 0)."""
        if not resumed:
            refuse_foreign_files(folder)
            return None
        state = saved_state(folder, identity)
        if state is None:
            run.truncate_metrics(-1)  # stopped before its first checkpoint: it starts again
            return None
        run.truncate_metrics(int(state["env_steps"]))
        try:
            loop.restore(state["ppo"])
        except BadInput as exc:
            raise BadInput(f"run {run.id}: {exc}") from None
        return state.get("last_eval")
