"""Each completed pretraining of a store, training loss beside held-out loss, as a markdown table: the
training loss averaged over the last `--window` steps, the held-out loss (val/loss, logged every
`validation_every` steps on the episodes `validation` held out) at its first and last evaluation and its
lowest with the step it was reached at, and, for behaviour cloning, the accuracies beside the majority
action's. A held-out loss still falling at the last step says the data is enough for the steps run; one
that rose from its lowest says the encoder began to learn the training episodes by heart (issue 38).

    python scripts/pretrain_losses.py --db sqlite:///docs/studies/doom-study.db
"""

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

import numpy as np  # noqa: E402

from tarp_core.store import Store  # noqa: E402


def fmt(value) -> str:
    return "-" if value is None else f"{value:.3f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--db", required=True, help="the store's URL")
    parser.add_argument("--window", type=int, default=1000, help="steps the last training loss is averaged over")
    args = parser.parse_args()
    if args.window < 1:
        parser.error("--window must be at least 1")
    store = Store(args.db, read_only=True)
    runs = [r for r in store.list_runs(kind="pretrain") if r.status == "completed"]
    if not runs:
        sys.exit(f"no completed pretraining runs in {args.db}")
    ids = [r.id for r in runs]
    series = {key: store.metric_series(ids, key) for key in
              ("loss", "val/loss", "bc/accuracy", "val/bc/accuracy", "val/bc/accuracy_majority")}
    print("| method (run) | steps | held-out share | training loss, last steps | held-out loss: first, last, "
          "lowest (step) | BC accuracy: training, held-out, majority action |")
    print("|---|---:|---:|---:|---:|---:|")
    for run in runs:
        steps, loss = series["loss"].get(run.id, (np.array([]), np.array([])))
        last_step = int(steps[-1]) if len(steps) else 0
        train = float(loss[steps > last_step - args.window].mean()) if len(steps) else None
        val_steps, val = series["val/loss"].get(run.id, (np.array([]), np.array([])))
        if len(val):
            lowest = int(np.argmin(val))
            held_out = f"{fmt(val[0])}, {fmt(val[-1])}, {fmt(val[lowest])} ({int(val_steps[lowest]):,})"
        else:
            held_out = "- (no validation)"
        accuracy = "-"
        acc_steps, acc = series["bc/accuracy"].get(run.id, (np.array([]), np.array([])))
        if len(acc):
            train_acc = float(acc[acc_steps > last_step - args.window].mean())
            val_acc = series["val/bc/accuracy"].get(run.id, (None, [None]))[1][-1]
            majority = series["val/bc/accuracy_majority"].get(run.id, (None, [None]))[1][-1]
            accuracy = f"{fmt(train_acc)}, {fmt(val_acc)}, {fmt(majority)}"
        share = run.config.get("validation") or 0
        print(f"| {run.method} ({run.id}) | {last_step:,} | {share:.0%} of each task's episodes | {fmt(train)} | {held_out} | {accuracy} |")


if __name__ == "__main__":
    main()
