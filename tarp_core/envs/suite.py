"""The env contract every suite module implements: a leaf that imports nothing of tarp but its errors.

    SUITE = Suite(name, pretrain_tasks, target_tasks, image_size, frame_stack, action_repeat, channels,
                  make_env=..., expert=...)

A suite module (tarp_core/envs/<name>.py, or a plug-in) builds one `Suite`; the registry
(tarp_core.envs.registry) finds it by name. `reset_seed` is the reset rule every suite's envs follow.
"""

from dataclasses import dataclass, field
from typing import Callable, Optional, Tuple

import numpy as np

from tarp_core.errors import unknown


@dataclass(frozen=True)
class Suite:
    """What a task suite offers: its tasks, default observation settings and experts.

    `make_env(task, seed=..., image_size=..., frame_stack=..., action_repeat=...,
    distractors=..., observation="pixels"|"state")` builds one gymnasium Env.
    `expert(task)` returns a Policy that solves `task` (it may read info["state"]); a plug-in suite
    may give its own; the built-in suites' experts are the policies layer's (envs import no
    policies): ask `tarp_core.policies.get_expert(suite, task)` for any suite's.
    """

    name: str
    pretrain_tasks: Tuple[str, ...]
    target_tasks: Tuple[str, ...]
    image_size: int
    frame_stack: int
    action_repeat: int
    channels: int
    make_env: Callable = field(repr=False)
    expert: Optional[Callable] = field(default=None, repr=False)
    discrete: bool = False  # discrete actions: `tarp transfer` trains PPO instead of SAC
    # The typical magnitude of each info["state"] field: the oracle baseline reads state / state_scale, so
    # that no field dwarfs the others (None: the state is already of order one, as dm_control's)
    state_scale: Optional[Tuple[float, ...]] = None

    @property
    def tasks(self) -> Tuple[str, ...]:
        return self.pretrain_tasks + tuple(t for t in self.target_tasks if t not in self.pretrain_tasks)

    def check_task(self, task: str) -> str:
        if task not in self.tasks:
            raise unknown(f"task for suite {self.name!r}:", task, self.tasks)
        return task


def reset_seed(rng: np.random.Generator, seed: Optional[int]) -> Tuple[np.random.Generator, int]:
    """(generator, seed) for an env reset: a given seed restarts the env's generator; without one the
    seed is drawn from it, so unseeded resets follow the constructor's seed and runs stay reproducible."""
    if seed is None:
        return rng, int(rng.integers(2**31))
    return np.random.default_rng(seed), seed
