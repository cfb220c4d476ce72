"""How much a run slows down when another process holds one of the two cores, per thread count.

For pretraining (tarp-bc), a frozen and a scratch walker-run transfer, each run is timed with
`--threads 1` and `--threads 2`, on the idle machine and with a one-core busy loop that the
benchmark starts (and stops). The default thread count of every command is 1; the JSON lines
give, per run kind, the wall times and the ratios that decide it:
  default_loaded_vs_threads1_loaded (the issue's bound: <= 1.5), threads2_loaded_vs_threads1_loaded,
  threads2_idle_vs_threads1_idle.
Usage: python benchmarks/busy_threads.py [--pretrain-steps 300] [--transfer-steps 2000]
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

DEFAULT_THREADS = 1  # what tarp's commands use unless told (tarp_core/config.py, tarp_cli)


def tarp(cwd: Path, *args) -> float:
    env = dict(os.environ, MUJOCO_GL="egl", TARP_DB=f"sqlite:///{cwd / 'runs.db'}")
    start = time.perf_counter()
    result = subprocess.run([sys.executable, "-m", "tarp_cli", *args], cwd=cwd, env=env, capture_output=True,
                            text=True)
    if result.returncode != 0:
        raise SystemExit(f"tarp {' '.join(args)} failed:\n{result.stderr[-3000:]}")
    return time.perf_counter() - start


def busy_core() -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", "while True: pass"])


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pretrain-steps", type=int, default=300)
    parser.add_argument("--transfer-steps", type=int, default=2000)
    args = parser.parse_args()
    root = Path(tempfile.mkdtemp(prefix="tarp-busy-"))
    tarp(root, "collect", "--env", "dmc", "--tasks", "stand,walk,walk_back", "--episodes", "1", "--max-steps", "200",
         "--distractors", "images")
    tarp(root, "pretrain", "--method", "tarp-bc", "--steps", "20", "--threads", "1")
    encoder = next(root.glob("checkpoints/pretrain-*/encoder.pt"))
    transfer = ["transfer", "--task", "run", "--steps", str(args.transfer_steps), "--set", "sac.initial_steps=500",
                "--set", f"eval_every={10 * args.transfer_steps}", "--set", "eval_episodes=1",
                "--set", "eval_episode_steps=1", "--device", "cpu"]
    kinds = {
        "pretrain": ["pretrain", "--method", "tarp-bc", "--steps", str(args.pretrain_steps),
                     "--set", "checkpoint_every=0"],
        "frozen_transfer": [*transfer, "--encoder", str(encoder)],
        "scratch_transfer": [*transfer, "--encoder", "scratch", "--steps", str(args.transfer_steps // 2)],
    }
    for kind, command in kinds.items():
        seconds = {}
        for loaded in (False, True):
            load = busy_core() if loaded else None
            try:
                for threads in (1, 2):
                    seconds[f"threads{threads}_{'loaded' if loaded else 'idle'}"] = tarp(
                        root, *command, "--threads", str(threads))
            finally:
                if load is not None:
                    load.kill()
                    load.wait()
        default = seconds[f"threads{DEFAULT_THREADS}_loaded"]
        print(json.dumps({"kind": kind, "wall_s": {k: round(v, 1) for k, v in seconds.items()},
                          "default_threads": DEFAULT_THREADS,
                          "default_loaded_vs_threads1_loaded": round(default / seconds["threads1_loaded"], 2),
                          "threads2_loaded_vs_threads1_loaded": round(seconds["threads2_loaded"] / seconds["threads1_loaded"], 2),
                          "threads2_idle_vs_threads1_idle": round(seconds["threads2_idle"] / seconds["threads1_idle"], 2),
                          "threads1_loaded_vs_idle": round(seconds["threads1_loaded"] / seconds["threads1_idle"], 2)}),
              flush=True)


if __name__ == "__main__":
    main()
