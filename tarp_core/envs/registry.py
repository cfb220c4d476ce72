"""The suite registry: `make(suite, task, ...)` is the one way to build an environment.

Registered suites are looked up by name; `gym:<id>` names any registered gymnasium env that renders
rgb_array (tarp_core.envs.gym_suite), its one task being the id. An installed plug-in adds a suite
with an entry point in the group `tarp.suites` naming a Suite or a callable returning one
(tarp_core.plugins); its module is imported when the suite is first used.
"""

from dataclasses import dataclass, field
from typing import Callable, Mapping, MutableMapping, Optional, Tuple

import numpy as np

from tarp_core.errors import BadInput, unknown
from tarp_core.plugins import SUITES_GROUP, PluginError, PluginRegistry

GYM_PREFIX = "gym:"
# `--set env.<key>=<value>`: the observation settings of `make` a command line may change.
ENV_OPTIONS = {"env.image_size": "image_size", "env.frame_stack": "frame_stack", "env.action_repeat": "action_repeat"}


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

    @property
    def tasks(self) -> Tuple[str, ...]:
        return self.pretrain_tasks + tuple(t for t in self.target_tasks if t not in self.pretrain_tasks)

    def check_task(self, task: str) -> str:
        if task not in self.tasks:
            raise unknown(f"task for suite {self.name!r}:", task, self.tasks)
        return task


def _plugin_suite(name: str, obj, origin: str) -> Callable[[], Suite]:
    """A plug-in's entry (a Suite, or a callable returning one) as a factory checking what it returns."""
    def factory() -> Suite:
        suite = obj() if callable(obj) and not isinstance(obj, Suite) else obj
        if not isinstance(suite, Suite):
            raise PluginError(f"{origin} gives {type(suite).__name__}, not a tarp_core.envs.Suite")
        if suite.name != name:
            raise PluginError(f"{origin}: the suite's name is {suite.name!r}; it must be the entry point's, {name!r}")
        return suite

    return factory


_SUITES: MutableMapping[str, Callable[[], Suite]] = PluginRegistry(SUITES_GROUP, _plugin_suite)


def register(name: str, factory: Callable[[], Suite]) -> None:
    """Register a suite factory; the suite module is imported only when the suite is used."""
    _SUITES[name] = factory


def suite_names():
    return tuple(_SUITES)


def get_suite(name: str) -> Suite:
    if isinstance(name, str) and name.startswith(GYM_PREFIX) and name[len(GYM_PREFIX):]:
        from tarp_core.envs.gym_suite import gym_suite

        return gym_suite(name[len(GYM_PREFIX):])
    if name not in _SUITES:
        raise unknown("env", name, suite_names() + (GYM_PREFIX + "<gymnasium id>",))
    return _SUITES[name]()


def reset_seed(rng: np.random.Generator, seed: Optional[int]) -> Tuple[np.random.Generator, int]:
    """(generator, seed) for an env reset: a given seed restarts the env's generator; without one the
    seed is drawn from it, so unseeded resets follow the constructor's seed and runs stay reproducible."""
    if seed is None:
        return rng, int(rng.integers(2**31))
    return np.random.default_rng(seed), seed


def env_options(overrides: Mapping) -> Tuple[dict, dict]:
    """Split `--set` values into ({make option: int} from the ENV_OPTIONS keys, the other values).

    An env.* key that is not one of them, or a value that is not a positive integer, is a BadInput.
    """
    options, rest = {}, {}
    for key, value in overrides.items():
        if not key.startswith("env."):
            rest[key] = value
            continue
        if key not in ENV_OPTIONS:
            raise unknown("env setting", key, tuple(ENV_OPTIONS))
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise BadInput(f"{key} expects a positive integer, got {value!r}")
        if ENV_OPTIONS[key] == "image_size":  # data no encoder can take is refused before it is collected
            from tarp_core.nets.encoder import conv_channels

            try:
                conv_channels(value)
            except ValueError as err:
                raise BadInput(f"{key}={value}: the encoder's {err}") from None
        options[ENV_OPTIONS[key]] = value
    return options, rest


def make(suite: str, task: str, seed: int = 0, **options):
    """Build the gymnasium Env for `task` of `suite` (see Suite.make_env for the options)."""
    s = get_suite(suite)
    s.check_task(task)
    return s.make_env(task, seed=seed, **options)
