"""The suite registry: `make(suite, task, ...)` is the one way to build an environment."""

from dataclasses import dataclass, field
from typing import Callable, Dict, Tuple

from tarp_core.errors import unknown


@dataclass(frozen=True)
class Suite:
    """What a task suite offers: its tasks, default observation settings and experts.

    `make_env(task, seed=..., image_size=..., frame_stack=..., action_repeat=...,
    distractors=..., observation="pixels"|"state")` builds one gymnasium Env.
    `expert(task)` returns a Policy that solves `task` (it may read info["state"]).
    """

    name: str
    pretrain_tasks: Tuple[str, ...]
    target_tasks: Tuple[str, ...]
    image_size: int
    frame_stack: int
    action_repeat: int
    channels: int
    make_env: Callable = field(repr=False)
    expert: Callable = field(repr=False)
    discrete: bool = False  # discrete actions: `tarp transfer` trains PPO instead of SAC

    @property
    def tasks(self) -> Tuple[str, ...]:
        return self.pretrain_tasks + tuple(t for t in self.target_tasks if t not in self.pretrain_tasks)

    def check_task(self, task: str) -> str:
        if task not in self.tasks:
            raise unknown(f"task for suite {self.name!r}:", task, self.tasks)
        return task


_SUITES: Dict[str, Callable[[], Suite]] = {}


def register(name: str, factory: Callable[[], Suite]) -> None:
    """Register a suite factory; the suite module is imported only when the suite is used."""
    _SUITES[name] = factory


def suite_names():
    return tuple(_SUITES)


def get_suite(name: str) -> Suite:
    if name not in _SUITES:
        raise unknown("env", name, suite_names())
    return _SUITES[name]()


def make(suite: str, task: str, seed: int = 0, **options):
    """Build the gymnasium Env for `task` of `suite` (see Suite.make_env for the options)."""
    s = get_suite(suite)
    s.check_task(task)
    return s.make_env(task, seed=seed, **options)
