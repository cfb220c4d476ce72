"""Seeds in one process against today's best practice, measured side by side in one run.

For a frozen and a scratch walker-run transfer (distracting `images`, 2x256 MLPs, batch 256, one
update per agent step after the warm-up), the same 5 seeds are trained
  * batched: one `tarp transfer --seeds 0,1,2,3,4` (one SAC with 5 members, envs in worker processes),
    with 1 and with 2 learner threads;
  * parallel: two single-seed processes at a time (`--seed-batch 1 --threads 1`, seeds split 3 + 2).
Each mode's aggregate env steps/s is the seeds' env steps over the wall time of its commands
(start-up included). Prints one JSON line per encoder with the rates and their ratios.
Usage: python benchmarks/seed_batch.py [--steps 3000] [--initial 1000] [--encoders frozen,scratch]
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SEEDS = [0, 1, 2, 3, 4]


def tarp(cwd: Path, *args) -> subprocess.Popen:
    env = dict(os.environ, MUJOCO_GL="egl", TARP_DB=f"sqlite:///{cwd / 'runs.db'}")
    return subprocess.Popen([sys.executable, "-m", "tarp_cli", "transfer", *args], cwd=cwd, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def wait(processes) -> None:
    for p in processes:
        _, err = p.communicate()
        if p.returncode != 0:
            raise SystemExit(f"tarp transfer failed:\n{err.decode()[-3000:]}")


def timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=3000, help="Env steps per seed.")
    parser.add_argument("--initial", type=int, default=1000, help="Env steps of random warm-up.")
    parser.add_argument("--encoders", default="frozen,scratch")
    args = parser.parse_args()
    root = Path(tempfile.mkdtemp(prefix="tarp-seed-batch-"))
    import torch

    from tarp_core.encoders import save_encoder
    from tarp_core.nets import ConvEncoder

    torch.manual_seed(0)
    encoder_file = save_encoder(root / "encoder.pt", ConvEncoder(), method="atc")
    for kind in args.encoders.split(","):
        source = str(encoder_file) if kind == "frozen" else "scratch"
        common = ["--env", "dmc", "--task", "run", "--encoder", source, "--steps", str(args.steps),
                  "--set", f"sac.initial_steps={args.initial}", "--set", "sac.batch_size=256",
                  "--set", "sac.update_every=1", "--set", f"eval_every={10 * args.steps}",
                  "--set", "eval_episodes=1", "--set", "eval_episode_steps=1", "--device", "cpu"]
        total = args.steps * len(SEEDS)
        seconds = {}
        for threads in (1, 2):
            folder = root / f"{kind}-batched-{threads}"
            folder.mkdir()
            seeds = ",".join(map(str, SEEDS))
            seconds[f"batched_{threads}_threads"] = timed(lambda: wait(
                [tarp(folder, *common, "--seeds", seeds, "--threads", str(threads))]))
        folder = root / f"{kind}-parallel"
        folder.mkdir()
        lanes = [SEEDS[0::2], SEEDS[1::2]]  # 3 + 2 seeds, one after another in each lane
        # Each lane is its own folder (store), so the two never wait on each other's database.
        for i in range(2):
            (folder / str(i)).mkdir()
        seconds["parallel_2_processes"] = timed(lambda: wait(
            [tarp(folder / str(i), *common, "--seeds", ",".join(map(str, lane)), "--seed-batch", "1",
                  "--threads", "1") for i, lane in enumerate(lanes)]))
        rates = {k: round(total / v, 1) for k, v in seconds.items()}
        best = max(rates["batched_1_threads"], rates["batched_2_threads"])
        print(json.dumps({"encoder": kind, "seeds": len(SEEDS), "env_steps_per_seed": args.steps,
                          "env_steps_per_s": rates, "wall_s": {k: round(v, 1) for k, v in seconds.items()},
                          "batched_vs_parallel": round(best / rates["parallel_2_processes"], 2)}), flush=True)


if __name__ == "__main__":
    main()
