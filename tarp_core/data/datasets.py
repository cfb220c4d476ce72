"""Where a collected dataset file goes and how its episodes are seeded (no env, no policy needed).

    dataset_path("datasets", "dmc", "walk", "noisy:0.3")  # datasets/dmc/walk-noisy0.3.h5
    episode_seed(seed, i)                                 # the reset seed of episode i

The collection itself (envs, policies, workers) is the run layer's: tarp_core.runs.collect.
"""

from pathlib import Path

import numpy as np

DEFAULT_OUT_DIR = "datasets"


def episode_seed(seed: int, index: int) -> int:
    """The environment seed of episode `index` of a collection with seed `seed` (fits in 32 bits)."""
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1)[0])


def policy_name(spec: str) -> str:
    """A file-name-safe label of a policy spec (noisy:0.3 -> noisy0.3, checkpoint:x/y.pt -> checkpoint-y)."""
    if spec.startswith("checkpoint:"):
        return "checkpoint-" + Path(spec.split(":", 1)[1]).stem
    return spec.replace(":", "")


def dataset_path(out_dir, suite: str, task: str, policy_spec: str) -> Path:
    """`<out_dir>/<suite>/<task>-<policy>.h5`, with the policy spec made file-name safe."""
    return Path(out_dir) / suite / f"{task}-{policy_name(policy_spec)}.h5"
