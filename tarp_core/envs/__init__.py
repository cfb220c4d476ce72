"""Environments: one module per suite, all reached through `make(suite, task, ...)`.

Pixel observations are uint8 `(frame_stack*C, H, W)`, oldest frame first; `info`
carries `state` (the oracle low-dimensional state) and `background_id`.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # headless MuJoCo; must precede any mujoco import

from tarp_core.envs.registry import Suite, get_suite, make, register, suite_names  # noqa: E402


def _dmc():
    from tarp_core.envs.dmc import SUITE

    return SUITE


register("dmc", _dmc)

__all__ = ["Suite", "get_suite", "make", "register", "suite_names"]
