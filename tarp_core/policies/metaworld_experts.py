"""Meta-World's scripted policies as tarp Policies: the metaworld suite's experts.

Each task's policy (metaworld.policies.ENV_POLICY_MAP["<task>-v3"]) is a hand-written controller
on the 39-d state (hand, gripper, object poses, previous frame, goal): it reads info["state"], so
it acts the same whatever the pixels show. It is queried once per agent step, and the env repeats
its action (action repeat 2).
"""

import warnings

import numpy as np

from tarp_core.errors import BadInput


class ScriptedPolicy:
    """Deterministic actions of Meta-World's scripted policy for one task, clipped to [-1, 1]
    (Meta-World clips them the same way, so the recorded action is the executed one)."""

    def __init__(self, task: str):
        from metaworld.policies import ENV_POLICY_MAP

        name = f"{task}-v3"
        if name not in ENV_POLICY_MAP:
            raise BadInput(f"no scripted Meta-World policy for {task!r}")
        self.name = f"scripted:{name}"
        self._policy = ENV_POLICY_MAP[name]()

    def reset(self, seed=None):
        pass  # the scripted policies keep no state between steps

    def act(self, obs, info):
        # A copy in float64: some policies edit the parsed observation in place.
        state = np.array(info["state"], dtype=np.float64)
        with warnings.catch_warnings():  # "Constant(s) may be too high": the env clips, as we do
            warnings.simplefilter("ignore")
            action = self._policy.get_action(state)
        return np.clip(np.asarray(action, np.float32), -1.0, 1.0)
