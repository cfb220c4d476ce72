"""Frozen-encoder transfers at the paper's sizes (1024x2 MLPs, batch 256) on a GPU: env steps/s for 1 and
for 5 seeds in one process, and the GPU's utilisation while they run (nvidia-smi, sampled twice a second).

Needs a CUDA device and the simulators (mujoco, dm-control; MuJoCo renders through EGL there).
Runs in well under 5 minutes of wall time at the defaults. Prints one JSON line per seed count as it
is measured (so a run cut short keeps what it measured), the last one holding them all.
Usage: python benchmarks/gpu_transfer.py [--steps 4000] [--initial 1000] [--device cuda] [--batches 1,5]
(`--device cpu` measures the same machine's CPUs as the baseline: scripts/device_check.sh runs both)
"""

import argparse
import json
import os
import subprocess
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")


class Utilisation:
    """Mean GPU utilisation (percent) reported by nvidia-smi while the block runs (None without it)."""

    def __init__(self, index: int):
        self.index, self.samples, self._stop = index, [], threading.Event()

    def _poll(self):
        while not self._stop.is_set():
            try:
                out = subprocess.run(["nvidia-smi", f"--id={self.index}", "--query-gpu=utilization.gpu",
                                      "--format=csv,noheader,nounits"], capture_output=True, text=True, timeout=5)
                self.samples.append(float(out.stdout.strip().splitlines()[0]))
            except (OSError, ValueError, IndexError, subprocess.SubprocessError):
                return
            self._stop.wait(0.5)

    def __enter__(self):
        self._thread = threading.Thread(target=self._poll, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(timeout=10)

    @property
    def mean(self):
        return round(sum(self.samples) / len(self.samples), 1) if self.samples else None


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=4000, help="Env steps per seed.")
    parser.add_argument("--initial", type=int, default=1000, help="Env steps of random warm-up.")
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--batches", default="1,5", help="Seeds per process to measure, comma-separated.")
    args = parser.parse_args()
    import torch

    from tarp_core.config import sac_config
    from tarp_core.devices import describe_device, resolve_device
    from tarp_core.encoders import save_encoder
    from tarp_core.nets import ConvEncoder
    from tarp_core.runs.transfer.learners import train_seeds
    from tarp_core.store import Store

    device = resolve_device(args.device)
    root = Path(tempfile.mkdtemp(prefix="tarp-gpu-"))
    torch.manual_seed(0)
    encoder = save_encoder(root / "encoder.pt", ConvEncoder(), method="atc")
    config = sac_config("dmc", "paper", {"steps": args.steps, "sac.initial_steps": args.initial,
                                         "eval_every": 10 * args.steps, "eval_episodes": 1, "eval_episode_steps": 1})
    result = {**describe_device(device), "hidden": int(config["sac.hidden"]), "batch": int(config["sac.batch_size"]),
              "env_steps_per_seed": args.steps}
    for count in (int(c) for c in args.batches.split(",")):
        seeds = list(range(count))
        store = Store(f"sqlite:///{root}/runs-{len(seeds)}.db")
        with Utilisation(device.index or 0) as gpu:
            start = time.perf_counter()
            train_seeds("dmc", "run", str(encoder), config, seeds, distractors="images", store=store,
                        checkpoint_root=root / "ckpt", device=str(device), env_workers=True)
            seconds = time.perf_counter() - start
        result[f"{len(seeds)}_seeds"] = {"env_steps_per_s": round(args.steps * len(seeds) / seconds, 1),
                                         "wall_s": round(seconds, 1), "gpu_utilisation_percent": gpu.mean}
        print(json.dumps(result), flush=True)


if __name__ == "__main__":
    main()
