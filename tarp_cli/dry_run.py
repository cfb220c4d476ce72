"""What `--dry-run` prints: each run a command would make, its key, the config it would record, and what the
store holds of that key."""

import json
from typing import Dict, List

import typer
from rich.console import Console
from rich.markup import escape

console = Console()  # stdout: what a dry run prints is its output

WOULD = {"done": "done: run {run_id} holds this key (a recipe reuses it; this command would train it again)",
         "unfinished": "unfinished: run {run_id} of this key has not ended (`tarp runs show {run_id}`)",
         "new": "new: no run of this key in the store"}


def print_dry_run(runs: List[Dict], as_json: bool) -> None:
    if as_json:
        typer.echo(json.dumps(runs, indent=2, default=str))
        return
    for run in runs:
        what = " ".join(str(run[k]) for k in ("kind", "method", "suite", "task") if run.get(k))
        console.print(escape(f"{what} seed {run['seed']}: key {run['key']}"), highlight=False)
        console.print("  " + escape(WOULD[run["state"]].format(run_id=run["run_id"])), highlight=False)
        for name in run.get("datasets", ()):
            console.print("  reads " + escape(name), highlight=False)
        console.print("  config: " + escape(", ".join(f"{k}={v!r}" for k, v in run["config"].items())),
                      highlight=False, soft_wrap=True)
    console.print("dry run: nothing was recorded", highlight=False)
