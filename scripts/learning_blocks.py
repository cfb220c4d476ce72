"""A long transfer's curve in blocks of env steps, as a markdown table: for each transfer run of a store, the
mean of its evaluations in each block (with a 95% normal interval over them), its training episodes' mean
return, and PPO's per-update diagnostics averaged over the block (SAC runs show '-' there). For reading a
pilot of one seed per method, where single evaluations swing by more than the effects (issue 38).

    python scripts/learning_blocks.py --db sqlite:///docs/studies/doom-pilot.db --block 250000
"""

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

import numpy as np  # noqa: E402

from tarp_core.report.curves import run_label  # noqa: E402
from tarp_core.store import Store  # noqa: E402

DIAGNOSTICS = ("ppo/approx_kl", "ppo/clip_fraction", "ppo/entropy")


def in_block(series, lo: int, size: int) -> np.ndarray:
    """The values of one run's (steps, values) series logged in the block (lo, lo + size]."""
    steps, values = series
    return values[(steps > lo) & (steps <= lo + size)]


def mean_with_interval(values: np.ndarray) -> str:
    if len(values) < 2:
        return f"{values[0]:.2f} (1)" if len(values) else "-"
    half = 1.96 * values.std(ddof=1) / np.sqrt(len(values))
    return f"{values.mean():.2f} +- {half:.2f} ({len(values)})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--db", required=True, help="the store's URL")
    parser.add_argument("--block", type=int, default=250_000, help="env steps per block")
    args = parser.parse_args()
    if args.block < 1:
        parser.error("--block must be at least 1")
    store = Store(args.db)
    runs = store.list_runs(kind="transfer")
    if not runs:
        sys.exit(f"no transfer runs in {args.db}")
    names = [f"{run_label(r.method, r.config, mark_raw=True)} seed {r.seed} (run {r.id})" for r in runs]
    ids = [r.id for r in runs]
    keys = ("eval/return", "eval/return_std", "train/return") + DIAGNOSTICS
    series = {key: store.metric_series(ids, key) for key in keys}  # each key read once, sliced per block
    last = max((int(steps[-1]) for steps, _ in series["eval/return"].values() if len(steps)), default=0)
    print("| env steps | " + " | ".join(f"{n}: evaluations" for n in names) + " | "
          + " | ".join(f"{n}: training episodes" for n in names) + " | "
          + " | ".join(f"{n}: approx KL, clip fraction, entropy" for n in names) + " |")
    print("|---|" + "---:|" * (3 * len(runs)))
    for lo in range(0, last, args.block):
        evaluations = [mean_with_interval(in_block(series["eval/return"][i], lo, args.block)) for i in ids]
        training = []
        for i in ids:
            returns = in_block(series["train/return"][i], lo, args.block)
            training.append(f"{returns.mean():.2f} ({len(returns)})" if len(returns) else "-")
        diagnostics = []
        for i in ids:
            kl, clip, entropy = (in_block(series[key][i], lo, args.block) for key in DIAGNOSTICS)
            diagnostics.append(f"{kl.mean():.3f}, {clip.mean():.2f}, {entropy.mean():.2f}" if len(kl) else "-")
        print(f"| ({lo:,}, {lo + args.block:,}] | " + " | ".join(evaluations + training + diagnostics) + " |")
    for r, name in zip(runs, names):
        eval_steps, _ = series["eval/return"][r.id]
        _, spread = series["eval/return_std"][r.id]
        if len(eval_steps):
            line = f"{name}, {r.status}: {len(eval_steps)} evaluations, the last at {int(eval_steps[-1]):,}"
            if len(spread):
                line += (f"; one evaluation's spread (std of its episodes) median {np.median(spread):.2f}, "
                         f"{spread.min():.2f}-{spread.max():.2f}")
            print(line)


if __name__ == "__main__":
    main()
