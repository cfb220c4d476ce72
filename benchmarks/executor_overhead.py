"""The cost of going through Ray: one tiny recipe (3 expert collections, one tarp-bc pretraining, a two-seed
frozen transfer) run with `--executor local` and with `--executor ray` (a local Ray instance that the
command starts and stops itself), each in a fresh folder and store, wall time of the whole command.
Usage: python benchmarks/executor_overhead.py
"""

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

RECIPE = """
description = "Overhead benchmark: one pretraining and a two-seed transfer at the tiny scale."
figure = "benchmark"
suite = "dmc"
plot = "transfer"

[[data]]
name = "expert"
tasks = "pretrain"
policy = "expert"

[[pretrain]]
methods = ["tarp-bc"]
data = "expert"

[transfer]
encoders = ["pretrained"]
tasks = "target"

[scales.tiny]
seeds = [0, 1]
"""


def main():
    root = Path(tempfile.mkdtemp(prefix="tarp-executors-"))
    recipe = root / "overhead.toml"
    recipe.write_text(RECIPE)
    seconds = {}
    for executor in ("local", "ray"):
        folder = root / executor
        folder.mkdir()
        env = dict(os.environ, MUJOCO_GL="egl", TARP_DB=f"sqlite:///{folder / 'runs.db'}", RAY_USAGE_STATS_ENABLED="0")
        start = time.perf_counter()
        result = subprocess.run([sys.executable, "-m", "tarp_cli", "experiment", "run", str(recipe), "--scale", "tiny",
                                 "--executor", executor, "--json"], cwd=folder, env=env, capture_output=True, text=True)
        seconds[executor] = time.perf_counter() - start
        if result.returncode != 0:
            raise SystemExit(f"--executor {executor} failed:\n{result.stderr[-3000:]}")
    print(json.dumps({"wall_s": {k: round(v, 1) for k, v in seconds.items()},
                      "ray_minus_local_s": round(seconds["ray"] - seconds["local"], 1),
                      "ray_vs_local": round(seconds["ray"] / seconds["local"], 2)}))


if __name__ == "__main__":
    main()
