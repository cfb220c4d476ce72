"""Environments: one module per suite, all reached through `make(suite, task, ...)`.

Pixel observations are uint8 `(frame_stack*C, H, W)`, oldest frame first; `info`
carries `state` (the oracle low-dimensional state) and `background_id`.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # headless MuJoCo; must precede any mujoco import

from tarp_core.envs.registry import (ENV_OPTIONS, env_options, get_suite, make, register,  # noqa: E402
                                     register_family, suite_names)
from tarp_core.envs.suite import Suite  # noqa: E402


def _suite(module: str):
    """A factory that imports tarp_core.envs.<module> (and its simulator) only when the suite is used."""
    def factory():
        from importlib import import_module

        return import_module(f"tarp_core.envs.{module}").SUITE

    return factory


register("dmc", _suite("dmc"))
register("metaworld", _suite("metaworld"))
register("driving", _suite("driving"))
register("doom", _suite("doom"))  # needs the extra: pip install 'tarp[doom]'


def _gym_suite(env_id: str):
    from tarp_core.envs.gym_suite import gym_suite

    return gym_suite(env_id)


register_family("gym:", _gym_suite, "<gymnasium id>")

__all__ = ["ENV_OPTIONS", "Suite", "env_options", "get_suite", "make", "register", "suite_names"]
