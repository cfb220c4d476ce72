"""Pretraining throughput of every method: the shared trainer against a bare PyTorch loop.

For each method, in this one run and process:
  * trainer: samples/s of `tarp_core.objectives.trainer.train` (batches sampled from the
    in-memory uint8 datasets, stacked by index, augmented, loss, backward, Adam step, logging),
  * bare: samples/s of a plain loop running the same objective (same networks, same loss,
    same optimiser, and the method's own random-shift augmentation, which is part of what
    atc, tarp-cql and the DrQ-style methods compute) on batches sampled once up front and
    held as tensors: what differs is the data path (drawing and stacking frames from the
    datasets by index), the NaN checks, logging and progress,
  * ratio trainer / bare (target >= 0.8: the trainer's data path costs at most 20%).
Both at batch 128 (appendix D) on --threads torch threads. Each method is measured in
alternating rounds (trainer, bare, trainer, ...) and the best round of each is kept, so a
burst of load elsewhere does not decide the ratio.
The data are real walker datasets collected here first (expert policies, distractors).
Usage: python benchmarks/pretrain_speed.py [--seconds 6] [--rounds 2] [--threads 2] [--methods a,b] [--json]
"""

import argparse
import json
import tempfile
import time
from pathlib import Path

import torch

from tarp_core.objectives import pretrain_config
from tarp_core.data.offline import OfflineData
from tarp_core.objectives import OBJECTIVES, make_objective
from tarp_core.objectives.augment import random_shift
from tarp_core.objectives.trainer import train
from tarp_core.runs.collect import collect

TASKS = ("stand", "walk", "walk_back")
BATCH = 128


def make_data(folder: Path, episodes: int, steps: int):
    return [str(collect("dmc", task, "expert", episodes, out_dir=folder, max_steps=steps, seed=i))
            for i, task in enumerate(TASKS)]


def step_rate(method: str, config: dict, data: OfflineData, seconds: float):
    """Steps/s of one short trainer run and of the bare loop, for `method`."""
    # How many steps fill `seconds`: one timed step of the bare loop gives the estimate.
    objective = make_objective(method, config, data.info)
    optimizer = torch.optim.Adam([p for p in objective.parameters() if p.requires_grad], lr=config["lr"])
    generator = torch.Generator().manual_seed(0)
    shift, probability = objective.augmentation
    batches = [data.sample(BATCH, generator, **objective.sample_kwargs) for _ in range(4)]

    def bare_step(i):
        batch = dict(batches[i % len(batches)])
        for key in objective.image_keys:
            batch[key] = random_shift(batch[key], shift, generator, probability)
        loss, _ = objective.loss(batch)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        objective.after_step()

    for i in range(2):  # warm-up
        bare_step(i)
    start = time.perf_counter()
    bare_step(0)
    steps = max(3, int(seconds / (time.perf_counter() - start)))

    def bare() -> float:
        start = time.perf_counter()
        for i in range(steps):
            bare_step(i)
        return steps / (time.perf_counter() - start)

    def trainer() -> float:
        times = {}

        def progress(phase, done, total, **fields):
            times[done] = time.perf_counter()

        fresh = make_objective(method, config, data.info)
        with tempfile.TemporaryDirectory() as folder:
            # Steps 1..2 warm up; the clock runs from step 2 to the last step, before the final save.
            train(fresh, data, dict(config, steps=steps + 2, checkpoint_every=0, log_every=max(1, steps // 4)),
                  checkpoint_dir=folder, progress=progress)
        return steps / (times[steps + 2] - times[2])

    return trainer, bare


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=6.0, help="Measuring time per round and loop.")
    parser.add_argument("--rounds", type=int, default=2, help="Alternating rounds per method; the best is kept.")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--methods", default=",".join(OBJECTIVES), help="Comma-separated methods.")
    parser.add_argument("--episodes", type=int, default=4, help="Episodes per task in the benchmark data.")
    parser.add_argument("--json", action="store_true", help="Print the rows as JSON.")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    unknown = [m for m in methods if m not in OBJECTIVES]
    if unknown:
        parser.error(f"unknown method {unknown[0]!r}; accepted: {', '.join(OBJECTIVES)}")

    rows = []
    with tempfile.TemporaryDirectory() as folder:
        files = make_data(Path(folder), args.episodes, 250)
        loaded = {}
        for method in methods:
            config = pretrain_config(method, "dmc", {"batch_size": BATCH, "threads": args.threads})
            gamma = OBJECTIVES[method].data_gamma(config)
            if gamma not in loaded:
                loaded[gamma] = OfflineData.load(files, frame_stack=3, gamma=gamma)
            trainer, bare = step_rate(method, config, loaded[gamma], args.seconds)
            best_trainer = best_bare = 0.0
            for _ in range(args.rounds):
                best_trainer = max(best_trainer, trainer())
                best_bare = max(best_bare, bare())
            rows.append({"method": method, "trainer_samples_per_s": best_trainer * BATCH,
                         "bare_samples_per_s": best_bare * BATCH, "ratio": best_trainer / best_bare})
            r = rows[-1]
            if not args.json:
                print(f"{method:12s} trainer {r['trainer_samples_per_s']:8.0f} samples/s   bare "
                      f"{r['bare_samples_per_s']:8.0f} samples/s   ratio {r['ratio']:.2f}", flush=True)
    if args.json:
        print(json.dumps({"threads": args.threads, "batch": BATCH, "rows": rows}, indent=2))
    else:
        print(f"\n| method | trainer samples/s | bare loop samples/s | ratio |\n|---|---|---|---|")
        for r in rows:
            print(f"| {r['method']} | {r['trainer_samples_per_s']:.0f} | {r['bare_samples_per_s']:.0f} | "
                  f"{r['ratio']:.2f} |")


if __name__ == "__main__":
    main()
