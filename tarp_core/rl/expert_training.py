"""State-based SAC experts, one per task, trained in lockstep in one process.

Each task is one member of a batched SAC (see sac.py), so training four walker
experts costs little more than training one. Expert weights are a 1-member actor
that reads `info["state"]`; `tarp_core.policies.expert` loads them.

The training state file carries the identity of the run that wrote it
(tarp_core.checkpoint_identity) and is continued only by that run: the run layer
(tarp_core.runs.expert.open_expert_run) reopens the unfinished store run that wrote it, and
`train_experts` refuses a state file of any other run.

Nothing here reads the env registry or opens a store run: the run layer (tarp_core.runs.expert)
passes the open run and `make_env(task, seed)`, the resolved suite's state-observing env of a task
(tarp_core.runs.expert.state_envs).
"""

from pathlib import Path
from typing import Callable, Dict, Optional, Sequence

import numpy as np
import torch

from tarp_core import checkpoint_identity as ownership
from tarp_core.config import ExpertArgs, SACArgs
from tarp_core.devices import resolve_device
from tarp_core.encoders import load_weights
from tarp_core.errors import BadInput
from tarp_core.progress import ProgressFn, no_progress
from tarp_core.rl.evaluate import mean_return
from tarp_core.rl.replay import FeatureReplay
from tarp_core.rl.sac import SAC


def save_expert(path: Path, sac: SAC, member: int, suite: str, task: str, state_dim: int, action_dim: int,
                config: Dict, eval_return: float, steps: int) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    sac_args = SACArgs.of(config)
    payload = {
        "actor": sac.actor.net.member_state_dict(member),
        "suite": suite, "task": task, "state_dim": state_dim, "action_dim": action_dim,
        "hidden": sac_args.hidden, "layers": sac_args.layers,
        "eval_return": float(eval_return), "agent_steps": int(steps), "config": dict(config),
    }
    tmp = path.with_suffix(path.suffix + ".partial")
    torch.save(payload, tmp)
    tmp.replace(path)


def _existing(out_dir, suite, tasks) -> Dict[str, Dict]:
    """The experts already in out_dir: a new actor replaces one only if it evaluates better."""
    found = {}
    for task in tasks:
        path = Path(out_dir) / f"{suite}-{task}.pt"
        if path.is_file():
            payload = _read(path, "an expert checkpoint")
            found[task] = {"path": str(path), "eval_return": float(payload["eval_return"]),
                           "agent_steps": int(payload["agent_steps"])}
    return found


def train_experts(suite: str, tasks: Sequence[str], config: Dict, out_dir: Path, seed: int = 0,
                  run=None, progress: ProgressFn = no_progress, threads: int = 1,
                  overwrite: bool = False, state_path: Optional[Path] = None, device: str = "cpu", *,
                  make_env: Callable) -> Dict[str, Dict]:
    """Train one SAC expert per task for config["steps"] agent steps; keep each task's best evaluated actor.

    `make_env(task, seed)` builds a task's env observing the state (tarp_core.runs.expert.state_envs);
    `suite` names the weight files and is recorded in them; `run` is an open store run (or None).

    Unless `overwrite`, an expert already in out_dir is replaced only by one that evaluates better.
    With `state_path`, the whole training state (networks, optimisers, replay, step) is saved there
    at every evaluation with the identity of (run's store, run id, config), and training continues
    from it when the file exists and carries that identity (BadInput otherwise; a store run then drops
    the metric rows it logged after the saved step).

    Returns {task: {"path", "eval_return", "agent_steps"}}. Weights land in out_dir/<suite>-<task>.pt.
    """
    torch.set_num_threads(threads)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    envs = [make_env(t, seed + 1000 * i) for i, t in enumerate(tasks)]
    eval_envs = [make_env(t, seed + 1000 * i + 500) for i, t in enumerate(tasks)]
    m = len(tasks)
    state_dim = envs[0].observation_space.shape[0]
    action_dim = envs[0].action_space.shape[0]
    torch_device = resolve_device(device)
    sac = SAC(state_dim, action_dim, config, members=m, device=torch_device)
    sac_args, loop = SACArgs.of(config), ExpertArgs.of(config)
    replay = FeatureReplay(sac_args.buffer_size, m, state_dim, action_dim, device=torch_device)
    gamma = sac_args.gamma
    total, initial = loop.steps, sac_args.initial_steps
    batch, eval_every = sac_args.batch_size, loop.eval_every
    episodes = loop.eval_episodes
    stop_at = loop.stop_at_return

    obs = np.stack([env.reset(seed=seed + 7 * i)[0] for i, env in enumerate(envs)])
    best: Dict[str, Dict] = {} if overwrite else _existing(out_dir, suite, tasks)
    first = 1
    identity = ownership.run_identity(run, config)
    if state_path is not None and Path(state_path).is_file():
        first = _load_state(state_path, sac, replay, rng, tasks, identity) + 1
        if hasattr(run, "truncate_metrics"):
            run.truncate_metrics(first - 1)
    episode_return, recent = np.zeros(m), [[] for _ in range(m)]
    for step in range(first, total + 1):
        if step <= initial:
            action = np.stack([env.action_space.sample() for env in envs]).astype(np.float32)
        else:
            action = sac.act(torch.from_numpy(obs).to(torch_device)).cpu().numpy()
        next_obs, acting_obs = np.empty_like(obs), np.empty_like(obs)
        reward, terminated = np.zeros(m, np.float32), np.zeros(m, bool)
        for i, env in enumerate(envs):
            o, r, term, trunc, _ = env.step(action[i])
            next_obs[i], reward[i], terminated[i] = o, r, term  # the transition's true next state
            episode_return[i] += r
            if term or trunc:
                recent[i] = (recent[i] + [episode_return[i]])[-5:]
                episode_return[i] = 0.0
                o, _ = env.reset()
            acting_obs[i] = o
        replay.add(obs, action, reward, terminated, next_obs)
        obs = acting_obs
        if step > initial:
            obs_b, act_b, rew_b, not_done, next_b = replay.sample(batch, rng)
            sac.update(obs_b, act_b, rew_b, gamma * not_done, next_b)
        if step % eval_every == 0 or step == total:
            for i, task in enumerate(tasks):
                ret = mean_return(eval_envs[i], _member_act(sac, i, m), episodes, seed=10_000 + step)
                if run is not None:
                    run.log(step, {f"{task}/eval_return": ret})
                if task not in best or ret >= best[task]["eval_return"]:
                    path = Path(out_dir) / f"{suite}-{task}.pt"
                    save_expert(path, sac, i, suite, task, state_dim, action_dim, config, ret, step)
                    best[task] = {"path": str(path), "eval_return": ret, "agent_steps": step}
            if state_path is not None:
                _save_state(state_path, sac, replay, rng, tasks, step, identity)
            if stop_at is not None and all(best[t]["eval_return"] >= float(stop_at) for t in tasks):
                progress("expert " + ",".join(tasks), step, step)
                break
        if step % 1000 == 0 or step == total:
            fields = {t: float(np.mean(recent[i])) for i, t in enumerate(tasks) if recent[i]}
            progress("expert " + ",".join(tasks), step, total, **fields)
            if run is not None and fields:
                run.log(step, {f"{t}/train_return": v for t, v in fields.items()})
    return best


def saved_identity(state_path) -> Optional[Dict]:
    """None when there is no training state at `state_path`, else the identity it carries ({} for none)."""
    path = Path(state_path)
    if not path.is_file():
        return None
    state = _read(path, "an expert training state")
    return dict(state.get(ownership.IDENTITY_KEY) or {})


def _save_state(path, sac: SAC, replay: FeatureReplay, rng, tasks, step: int, identity: Dict) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {"tasks": list(tasks), "step": step, "sac": sac.training_state(), "replay": replay.state_dict(),
             "rng": rng.bit_generator.state, "torch_rng": torch.get_rng_state(),
             ownership.IDENTITY_KEY: dict(identity)}
    tmp = path.with_suffix(path.suffix + ".partial")
    torch.save(state, tmp)
    tmp.replace(path)  # a crash mid-save keeps the previous state


def _read(path, what: str) -> Dict:
    """A file of tarp's, weights only; BadInput in one line for anything else (a crafted pickle included)."""
    try:
        state = load_weights(path)
    except Exception as err:  # noqa: BLE001 - any unreadable or foreign file is the same bad input
        raise BadInput(f"{path} is not {what} ({type(err).__name__})") from None
    if not isinstance(state, dict):
        raise BadInput(f"{path} is not {what}")
    return state


def _load_state(path, sac: SAC, replay: FeatureReplay, rng, tasks, identity: Dict) -> int:
    state = _read(path, "an expert training state")
    ownership.check_identity(state.get(ownership.IDENTITY_KEY), identity, path)
    if state["tasks"] != list(tasks):
        raise BadInput(f"{path} holds the training state of tasks {state['tasks']}, not {list(tasks)}")
    sac.load_training_state(state["sac"])
    replay.load_state_dict(state["replay"])
    rng.bit_generator.state = state["rng"]
    torch.set_rng_state(state["torch_rng"])
    return int(state["step"])


def evaluate_expert(task: str, policy, make_env: Callable, episodes: int = 10, seed: int = 12345, run=None,
                    progress: ProgressFn = no_progress) -> Dict:
    """Mean return of `policy` (an expert reading the state, so no frames are rendered) over `episodes`
    fresh episodes of `make_env(task, seed + k)`, k = 0, 1, ... (seeded seed + k).

    `run` is an open store run (the run layer's expert run with method "eval") or None: each
    episode's return is logged (EPISODE_RETURN_KEY) and then expert/mean_return, the fixed reference
    normalised report scores divide by (tarp_core/report/normalise.py). Returns {"task", "episodes",
    "mean_return", "std_return", "min_return", "run_id"}.
    """
    from tarp_core.report.normalise import EPISODE_RETURN_KEY, EXPERT_RETURN_KEY
    from tarp_core.rl.evaluate import run_episodes

    if episodes < 1:
        raise BadInput(f"--episodes must be at least 1, got {episodes}")
    returns = []
    for k in range(episodes):
        returns += run_episodes(make_env(task, seed + k), policy.act, 1, seed + k)
        if run is not None:
            run.log(k, {EPISODE_RETURN_KEY: returns[-1]})
        progress(f"eval {task}", k + 1, episodes, ret=float(np.mean(returns)))
    row = {"task": task, "episodes": episodes, "mean_return": float(np.mean(returns)),
           "std_return": float(np.std(returns)), "min_return": float(np.min(returns)),
           "run_id": None if run is None else run.id}
    if run is not None:
        run.log(episodes, {EXPERT_RETURN_KEY: row["mean_return"], "expert/std_return": row["std_return"],
                           "expert/min_return": row["min_return"]})
    return row


def _member_act(sac: SAC, member: int, members: int):
    """A deterministic act(obs, info) for one member (other members see zeros)."""
    def act(obs, info):
        full = torch.zeros(members, obs.shape[0], device=sac.device)
        full[member] = torch.from_numpy(np.asarray(obs, np.float32))
        return sac.act(full, deterministic=True)[member].cpu().numpy()
    return act
