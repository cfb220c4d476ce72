"""Where a collected dataset file goes and how its episodes are seeded (no env, no policy needed).

    dataset_path("datasets", "dmc", "walk", "noisy:0.3")  # datasets/dmc/walk-noisy0.3.h5
    episode_seed(seed, i)                                 # the reset seed of episode i

The collection itself (envs, policies, workers) is the run layer's: tarp_core.runs.collect.
"""

from pathlib import Path

import numpy as np

from tarp_core.paths import inside, safe_name


def episode_seed(seed: int, index: int) -> int:
    """The environment seed of episode `index` of a collection with seed `seed` (fits in 32 bits)."""
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1)[0])


def policy_name(spec: str) -> str:
    """A file-name-safe label of a policy spec (noisy:0.3 -> noisy0.3, checkpoint:x/y.pt -> checkpoint-y)."""
    spec = str(spec)
    if spec.startswith("checkpoint:"):
        return safe_name("checkpoint-" + Path(spec.split(":", 1)[1]).stem)
    return safe_name(spec.replace(":", ""))


def dataset_path(out_dir, suite: str, task: str, policy_spec: str) -> Path:
    """`<out_dir>/<suite>/<task>-<policy>.h5`, every part made file-name safe (they may come from a file:
    a Minari import's metadata), refused if it would land outside `out_dir`."""
    return inside(out_dir, Path(out_dir) / safe_name(suite) / f"{safe_name(task)}-{policy_name(policy_spec)}.h5")
