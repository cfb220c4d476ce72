"""Data-collection policies: `make_policy(spec, ...)` with spec expert | random | noisy:<std> | checkpoint:<path>.

A policy has `reset(seed)` and `act(obs, info) -> action`; experts may read info["state"].
"""

import numpy as np

from tarp_core.data.datasets import policy_name  # noqa: F401 - the label is the dataset file's; kept importable here
from tarp_core.errors import BadInput
from tarp_core.policies.experts import EXPERTS, get_expert  # noqa: F401 - importing it provides the suites' experts

POLICY_SPECS = ("expert", "random", "noisy:<std>", "checkpoint:<path>")


class RandomPolicy:
    def __init__(self, action_space, seed=0):
        self.action_space = action_space
        self.action_space.seed(seed)

    def reset(self, seed=None):
        if seed is not None:
            self.action_space.seed(seed)

    def act(self, obs, info):
        return self.action_space.sample()


class NoisyPolicy:
    """The expert's action plus Gaussian noise of std `std`, clipped to the action bounds."""

    def __init__(self, base, std: float, action_space, seed=0):
        self.base, self.std, self.action_space = base, std, action_space
        self.rng = np.random.default_rng(seed)

    def reset(self, seed=None):
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.base.reset(seed)

    def act(self, obs, info):
        action = np.asarray(self.base.act(obs, info), np.float32)
        noisy = action + self.rng.normal(0.0, self.std, action.shape).astype(np.float32)
        return np.clip(noisy, self.action_space.low, self.action_space.high)


def make_policy(spec: str, suite: str, task: str, env, seed: int = 0):
    """Build the behaviour policy named by `spec` for `task` of `suite`; BadInput for a bad spec."""
    if spec == "random":
        return RandomPolicy(env.action_space, seed)
    if spec == "expert":
        return get_expert(suite, task)
    if spec.startswith("noisy:"):
        raw = spec.split(":", 1)[1]
        try:
            std = float(raw)
        except ValueError:
            raise BadInput(f"noisy policy needs a number for its std, got {raw!r} (e.g. noisy:0.3)") from None
        if std < 0:
            raise BadInput(f"noisy policy std must be >= 0, got {std}")
        return NoisyPolicy(get_expert(suite, task), std, env.action_space, seed)
    if spec.startswith("checkpoint:"):
        from tarp_core.policies.expert import load_expert_file

        return load_expert_file(spec.split(":", 1)[1])
    raise BadInput(f"unknown policy {spec!r}; accepted: {', '.join(POLICY_SPECS)}")
