"""The envs of lockstep members: one training and one evaluation env per member, each member's
pair in a worker process of its own, so that the envs step while the learner updates.

    envs = MemberEnvs([EnvSpec(...), ...], [EnvSpec(...), ...], workers=True)
    envs.step_async(actions)          # every member's train env starts its step
    ...                               # the learner updates meanwhile
    results = envs.step_wait()        # [(obs, reward, terminated, truncated, info), ...]

Each env is built from its `EnvSpec` by the same function (`make_transfer_env`) in the worker as in
this process, so a member's transitions do not depend on where its env runs. Workers end with their
parent. The learners (tarp_core.rl.offpolicy) take a MemberEnvs already built and never import this
module: the run layer (tarp_core.runs.transfer.learners) builds it.
"""

import multiprocessing as mp
import os
from dataclasses import dataclass, field
from typing import Any, Dict, Optional, Sequence

import numpy as np

from tarp_core.env_roles import EVAL, TRAIN
from tarp_core.workers import WorkerProcess


@dataclass(frozen=True)
class EnvSpec:
    """What make_transfer_env needs to build one member's env."""

    suite: str
    task: str
    seed: int
    distractors: Optional[str]  # None: the suite's default (state envs render none)
    observation: str
    episode_steps: Optional[int] = None
    options: Dict = field(default_factory=dict)  # make's observation settings (Representation.env_options)


def make_transfer_env(suite, task, seed, distractors, observation, episode_steps=None, options=None):
    """The target task's env; `episode_steps` (config "episode_steps") caps an episode's agent steps;
    `options` are make's observation settings (Representation.env_options)."""
    from tarp_core.envs import make

    chosen = {} if distractors is None else {"distractors": distractors}  # None: the suite's default
    env = make(suite, task, seed=seed, observation=observation, **chosen, **(options or {}))
    if episode_steps is not None:
        from gymnasium.wrappers import TimeLimit

        env = TimeLimit(env, max_episode_steps=int(episode_steps))
    return env


def build_env(spec: EnvSpec):
    return make_transfer_env(spec.suite, spec.task, spec.seed, spec.distractors, spec.observation,
                             spec.episode_steps, spec.options)


class _LocalPair:
    """A member's two envs in this process, with the worker's command interface."""

    def __init__(self, train: EnvSpec, evaluation: EnvSpec):
        self.envs = {TRAIN: build_env(train), EVAL: build_env(evaluation)}
        self._pending = None

    def send(self, command):
        self._pending = _execute(self.envs, command)

    def recv(self):
        result, self._pending = self._pending, None
        return result

    def close(self):
        for env in self.envs.values():
            env.close()


def _execute(envs: Dict[str, Any], command):
    op, which, arg = command
    env = envs[which]
    if op == "reset":
        return env.reset(seed=int(arg))
    if op == "step":
        return env.step(arg)
    if op == "spaces":
        return env.observation_space, env.action_space
    raise ValueError(f"unknown env command {op!r}")


def _serve_pair(conn, train: EnvSpec, evaluation: EnvSpec) -> None:
    """A member's worker: build its two envs, then execute each command until None."""
    from tarp_core.workers import serve

    serve(conn, lambda: {TRAIN: build_env(train), EVAL: build_env(evaluation)}, _execute,
          lambda envs: [env.close() for env in envs.values()])


class MemberEnvs:
    """M members' (train, eval) env pairs; `workers` puts each pair in its own process."""

    def __init__(self, train: Sequence[EnvSpec], evaluation: Sequence[EnvSpec], workers: bool = True,
                 gpu: Optional[int] = None):
        if len(train) != len(evaluation):
            raise ValueError("one evaluation env per training env")
        self.members = len(train)
        if workers:
            # Software rendering in the calling thread (no llvmpipe thread pool per worker), set before
            # the workers import mujoco; spawn, as torch and MuJoCo's GL contexts do not survive fork.
            os.environ.setdefault("LP_NUM_THREADS", "0")
            if gpu is not None:  # MuJoCo's EGL renders on the learner's GPU
                os.environ.setdefault("MUJOCO_EGL_DEVICE_ID", str(gpu))
            context = mp.get_context("spawn")
            self._pairs = [WorkerProcess(context, _serve_pair, (t, e), name=f"env worker tarp-env-{t.seed}")
                           for t, e in zip(train, evaluation)]
            for pair in self._pairs:
                pair.recv()  # raises if the env could not be built
        else:
            self._pairs = [_LocalPair(t, e) for t, e in zip(train, evaluation)]
        self._closed = False

    def spaces(self):
        """(observation space, action space) of the envs (member 0's training env)."""
        self._pairs[0].send(("spaces", TRAIN, None))
        return self._pairs[0].recv()

    def reset(self, seeds: Dict[int, int], which: str = TRAIN) -> Dict[int, tuple]:
        """Reset the named members' envs with their seeds: {member: (obs, info)}."""
        for m, seed in seeds.items():
            self._pairs[m].send(("reset", which, seed))
        return {m: self._pairs[m].recv() for m in seeds}

    def step_async(self, actions: Dict[int, np.ndarray], which: str = TRAIN) -> None:
        self._waiting = list(actions)
        for m, action in actions.items():
            self._pairs[m].send(("step", which, action))

    def step_wait(self) -> Dict[int, tuple]:
        """{member: (obs, reward, terminated, truncated, info)} of the step started by step_async."""
        waiting, self._waiting = self._waiting, []
        return {m: self._pairs[m].recv() for m in waiting}

    def step(self, actions: Dict[int, np.ndarray], which: str = TRAIN) -> Dict[int, tuple]:
        self.step_async(actions, which)
        return self.step_wait()

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            for pair in self._pairs:
                pair.close()

    def __enter__(self) -> "MemberEnvs":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
