"""State-based SAC experts, one per task, trained in lockstep on the off-policy loop of transfers.

Each task is one member of the batched SAC of tarp_core.rl.offpolicy (the loop transfers train on, with
its evaluation and its resume checkpoints), so training four walker experts costs little more than
training one; the experts read the env's state (the oracle representation). After each evaluation a
task's actor replaces its expert file when it evaluates at least as well as the one there. Expert
weights are a 1-member actor that reads `info["state"]`; `tarp_core.policies.expert` loads them.

An expert's steps are agent steps (its config's `steps`, `eval_every`, `sac.initial_steps`); the loop
counts env steps (agent steps x action repeat), and `loop_config` converts. Nothing here reads the env
registry or opens a store run: the run layer (tarp_core.runs.expert) builds the members' envs, opens the
run, gives each task a view of it to log to, and says whether the run continues from its checkpoints.
"""

from pathlib import Path
from typing import Callable, Dict, List, Sequence

import numpy as np
import torch

from tarp_core.config import ExpertArgs, SACArgs
from tarp_core.encoders import load_weights
from tarp_core.errors import BadInput
from tarp_core.progress import ProgressFn, no_progress
from tarp_core.rl.offpolicy import SACTransfer
from tarp_core.rl.representation import Representation
from tarp_core.rl.sac import SAC


def save_expert(path: Path, sac: SAC, member: int, suite: str, task: str, state_dim: int, action_space,
                config: Dict, eval_return: float, steps: int) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    sac_args = SACArgs.of(config)
    payload = {
        "actor": sac.actor.net.member_state_dict(member),
        "suite": suite, "task": task, "state_dim": state_dim, "action_dim": int(action_space.shape[0]),
        "action_low": np.asarray(action_space.low, np.float32).tolist(),  # the actor's [-1, 1] is scaled to these
        "action_high": np.asarray(action_space.high, np.float32).tolist(),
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


def loop_config(config: Dict, repeat: int) -> Dict:
    """The off-policy loop's config for an expert's: its agent-step counts in env steps, algo "sac"."""
    loop, sac = ExpertArgs.of(config), SACArgs.of(config)
    return {**config, "algo": "sac", "steps": loop.steps * repeat, "eval_every": loop.eval_every * repeat,
            "sac.initial_steps": sac.initial_steps * repeat}


def member_seeds(seed: int, tasks: Sequence[str]) -> List[int]:
    """Each task's seed (its env's episodes, its networks, its generator): the run's seed, 1000 apart."""
    return [int(seed) + 1000 * i for i in range(len(tasks))]


def train_experts(envs, suite: str, tasks: Sequence[str], config: Dict, out_dir: Path, runs: Sequence,
                  folders: Sequence[Path], resumed: bool, *, seed: int = 0, repeat: int,
                  progress: ProgressFn = no_progress, threads: int = 1, overwrite: bool = False,
                  device: torch.device = torch.device("cpu")) -> Dict[str, Dict]:
    """Train one SAC expert per task for config["steps"] agent steps; keep each task's best evaluated actor.

    `envs` holds one (train, eval) env pair per task, observing the state, seeded by `member_seeds` (see
    tarp_core.rl.member_envs), stepping `repeat` env steps per agent step; `runs` one metrics sink per
    task (an object with log, flush, truncate_metrics, id, config, as tarp_core.store.ActiveRun), each
    task's resume checkpoint in its folder of `folders`, continued when `resumed` (see
    tarp_core.rl.offpolicy). Unless `overwrite`, an expert already in out_dir is replaced only by one
    that evaluates at least as well. Stops early once every task's best return reaches
    config["stop_at_return"].

    Returns {task: {"path", "eval_return", "agent_steps"}}. Weights land in out_dir/<suite>-<task>.pt.
    """
    torch.set_num_threads(threads)
    rep = Representation("oracle", "expert", env_options={"action_repeat": int(repeat), "frame_stack": 1})
    batch = SACTransfer(rep, envs, loop_config(config, repeat), member_seeds(seed, tasks), device)
    best: Dict[str, Dict] = {} if overwrite else _existing(out_dir, suite, tasks)
    stop_at = ExpertArgs.of(config).stop_at_return

    def keep_best(env_steps: int, returns: List[float]) -> bool:
        for i, (task, ret) in enumerate(zip(tasks, returns)):
            if task not in best or ret >= best[task]["eval_return"]:
                path = Path(out_dir) / f"{suite}-{task}.pt"
                save_expert(path, batch.sac, i, suite, task, batch.state_dim, batch.action_space, config, ret,
                            env_steps // repeat)
                best[task] = {"path": str(path), "eval_return": float(ret), "agent_steps": env_steps // repeat}
        return stop_at is not None and all(best[t]["eval_return"] >= float(stop_at) for t in tasks)

    def in_agent_steps(label, env_steps, total, sps=None, **fields):  # an expert's steps are agent steps
        progress(label, env_steps // repeat, total // repeat, **fields)

    batch.fit(runs, folders, [resumed] * len(tasks), label="expert " + ",".join(tasks), progress=in_agent_steps,
              on_evaluation=keep_best)
    return best


def _read(path, what: str) -> Dict:
    """A file of tarp's, weights only; BadInput in one line for anything else (a crafted pickle included)."""
    try:
        state = load_weights(path)
    except Exception as err:  # noqa: BLE001 - any unreadable or foreign file is the same bad input
        raise BadInput(f"{path} is not {what} ({type(err).__name__})") from None
    if not isinstance(state, dict):
        raise BadInput(f"{path} is not {what}")
    return state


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
