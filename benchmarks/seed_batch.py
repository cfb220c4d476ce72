"""Seeds in one process against today's best practice, measured side by side in one run.

For a frozen and a scratch walker-run transfer (distracting `images`, 2x256 MLPs, batch 256, one
update per agent step after the warm-up), the same 5 seeds are trained
  * batched: one `tarp transfer --seeds 0,1,2,3,4 --lanes 1` (one SAC with 5 members, envs in worker
    processes), with 1 and with 2 learner threads;
  * default: `tarp transfer --seeds 0,1,2,3,4` as it is typed (lanes: one per free core, issue 37);
  * by hand in lanes: `--seeds 0,1,2` and `--seeds 3,4` in two processes at once (`--lanes 1` each);
  * parallel: two single-seed processes at a time by hand (`--seed-batch 1 --threads 1`, seeds split 3 + 2).
Each mode's aggregate env steps/s is the seeds' env steps over the wall time of its commands
(start-up included). Prints one JSON line per encoder with the rates and their ratios. The default's
lanes follow the free cores (the load average): run it on an idle machine.
Usage: python benchmarks/seed_batch.py [--steps 3000] [--initial 1000] [--encoders frozen,scratch]
                                       [--modes batched_1_threads,batched_2_threads,default,by_hand_lanes,parallel_2_processes]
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
MODES = ("batched_1_threads", "batched_2_threads", "default", "by_hand_lanes", "parallel_2_processes")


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
    parser.add_argument("--modes", default=",".join(MODES))
    args = parser.parse_args()
    modes = args.modes.split(",")
    root = Path(tempfile.mkdtemp(prefix="tarp-seed-batch-"))
    import torch

    from tarp_core.encoders import save_encoder
    from tarp_core.nets import ConvEncoder

    torch.manual_seed(0)
    encoder_file = save_encoder(root / "encoder.pt", ConvEncoder(), method="atc")
    for kind in args.encoders.split(","):
        source = str(encoder_file) if kind == "frozen" else "scratch"
        frozen = ["--features", "raw"] if kind == "frozen" else []  # a file of no store's pretraining
        common = ["--env", "dmc", "--task", "run", "--encoder", source, *frozen, "--steps", str(args.steps),
                  "--set", f"sac.initial_steps={args.initial}", "--set", "sac.batch_size=256",
                  "--set", "sac.update_every=1", "--set", f"eval_every={10 * args.steps}",
                  "--set", "eval_episodes=1", "--set", "eval_episode_steps=1", "--device", "cpu"]
        total = args.steps * len(SEEDS)
        seconds = {}
        seeds = ",".join(map(str, SEEDS))
        for mode in modes:
            folder = root / f"{kind}-{mode}"
            folder.mkdir()
            if mode.startswith("batched_"):
                threads = mode.split("_")[1]
                seconds[mode] = timed(lambda: wait([tarp(folder, *common, "--seeds", seeds, "--lanes", "1",
                                                         "--threads", threads)]))
            elif mode == "default":
                seconds[mode] = timed(lambda: wait([tarp(folder, *common, "--seeds", seeds)]))
            elif mode == "by_hand_lanes":  # what the default does, typed in two terminals
                halves = [SEEDS[:3], SEEDS[3:]]
                for i in range(2):
                    (folder / str(i)).mkdir()
                seconds[mode] = timed(lambda: wait(
                    [tarp(folder / str(i), *common, "--seeds", ",".join(map(str, half)), "--lanes", "1",
                          "--threads", "1") for i, half in enumerate(halves)]))
            else:
                lanes = [SEEDS[0::2], SEEDS[1::2]]  # 3 + 2 seeds, one after another in each lane
                # Each lane is its own folder (store), so the two never wait on each other's database.
                for i in range(2):
                    (folder / str(i)).mkdir()
                seconds[mode] = timed(lambda: wait(
                    [tarp(folder / str(i), *common, "--seeds", ",".join(map(str, lane)), "--seed-batch", "1",
                          "--lanes", "1", "--threads", "1") for i, lane in enumerate(lanes)]))
        rates = {k: round(total / v, 1) for k, v in seconds.items()}
        out = {"encoder": kind, "seeds": len(SEEDS), "env_steps_per_seed": args.steps, "env_steps_per_s": rates,
               "wall_s": {k: round(v, 1) for k, v in seconds.items()}}
        if "parallel_2_processes" in rates:
            out["vs_parallel_by_hand"] = {k: round(v / rates["parallel_2_processes"], 2) for k, v in rates.items()}
        print(json.dumps(out), flush=True)


if __name__ == "__main__":
    main()
