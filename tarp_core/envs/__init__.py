"""Environments: one module per suite, all reached through `make(suite, task, ...)`.

Pixel observations are uint8 `(frame_stack*C, H, W)`, oldest frame first; `info`
carries `state` (the oracle low-dimensional state) and `background_id`.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # headless MuJoCo; must precede any mujoco import

from tarp_core.envs.registry import (ENV_OPTIONS, Suite, env_options, get_suite, make, register,  # noqa: E402
                                     suite_names)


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

__all__ = ["ENV_OPTIONS", "Suite", "env_options", "get_suite", "make", "register", "suite_names"]
