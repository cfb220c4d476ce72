"""`tarp experiment`: the paper's experiments as recipes (tarp_core/recipes/*.toml) run with one command."""

import contextlib
import json
import sys
from typing import Optional
from pathlib import Path

import typer

from tarp_cli.context import existing_store, get_store
from rich.markup import escape

from rich.console import Console

from tarp_cli.progress import console, rich_progress
from tarp_core.recipes.recipe import scale_abouts


def register(app: typer.Typer) -> None:
    experiment_app = typer.Typer(help="The paper's experiments as recipes: list them, see a plan, run one.",
                                 no_args_is_help=True)
    experiment_app.command("list")(list_recipes)
    experiment_app.command("show")(show)
    experiment_app.command("run")(run)
    app.add_typer(experiment_app, name="experiment")


output = Console()  # what list and show print goes to stdout; run's log lines and progress to stderr
SCALE_HELP = "The budgets: " + "; ".join(f"{name} ({about})" for name, about in scale_abouts().items()) + "."


def list_recipes(as_json: bool = typer.Option(False, "--json", help="Print the recipes as JSON.")):
    """The recipes, each with the paper's figure it reproduces."""
    from tarp_core.recipes import load_recipe, recipe_names

    recipes = [load_recipe(n) for n in recipe_names()]
    if as_json:
        typer.echo(json.dumps([{"name": r.name, "figure": r.figure, "suite": r.suite, "plot": r.plot,
                                "description": r.description} for r in recipes], indent=2))
        return
    from rich.table import Table

    table = Table("recipe", "the paper's", "suite")
    for r in recipes:
        table.add_row(r.name, r.figure, r.suite)
    output.print(table)
    output.print("what one runs: tarp experiment show <recipe> --scale tiny|small|paper; "
                  "run it: tarp experiment run <recipe> --scale ...")


def show(
    name: str = typer.Argument(..., help="Recipe name (see tarp experiment list) or path of a recipe .toml file."),
    scale: str = typer.Option("small", "--scale", help=SCALE_HELP),
    root: Path = typer.Option(Path("."), "--root", help="The folder `experiment run --root` was given (where "
                                                       "the recipe's partial experts would be)."),
    as_json: bool = typer.Option(False, "--json", help="Print the plan as JSON."),
):
    """The runs a recipe makes at a scale, in the order they run, and which of them the store (--db) already
    holds: done (reused by `experiment run`), unfinished (continued), todo, or waiting on a run not done yet.
    Nothing is run; without a store only the plan is shown."""
    from tarp_core.recipes import load_recipe, plan
    from tarp_core.recipes.status import STATES, recipe_status

    recipe = load_recipe(name)
    jobs = plan(recipe, scale)
    store = existing_store()
    states = recipe_status(recipe, scale, store, root) if store is not None else None
    if as_json:
        typer.echo(json.dumps([{"stage": j.stage, "key": j.key, "params": dict(j.params), "tags": dict(j.tags),
                                **({"state": s.state, "run_id": s.run_id, "step": s.step} if states else {})}
                               for j, s in zip(jobs, states or [None] * len(jobs))], indent=2))
        return
    output.print(escape(f"{recipe.name} ({recipe.figure}): {recipe.description}"), highlight=False)
    if states is None:
        output.print(f"at scale {scale}: {len(jobs)} runs (no store here to say which are done: name one with --db)")
    else:
        counts = {state: sum(s.state == state for s in states) for state in STATES}
        output.print(f"at scale {scale}: {len(jobs)} runs; in the store: "
                      + ", ".join(f"{n} {state}" for state, n in counts.items() if n))
    for i, job in enumerate(jobs, 1):
        state = states[i - 1] if states is not None else None
        mark = "" if state is None else f"{state.state:<10} " + (
            f"run {state.run_id:<6}" if state.run_id is not None else " " * 10)
        at = f" (at step {state.step:,}: continues from its last checkpoint)" if state and state.step is not None else ""
        output.print(f"{i:4d}. {mark}{escape(job.key)}{at}", highlight=False)


def run(
    name: str = typer.Argument(..., help="Recipe name (see tarp experiment list) or path of a recipe .toml file."),
    scale: str = typer.Option("small", "--scale", help=SCALE_HELP),
    workers: int = typer.Option(1, "--workers", min=1,
                                help="Processes: independent runs of a stage run this many at a time (one torch "
                                     "thread each); collections use them as collection workers."),
    threads: Optional[int] = typer.Option(None, "--threads", min=1,
                                          help="Torch threads per run (default 1: two threads wait on each "
                                               "other whenever another job holds a core; docs/results.md)."),
    root: Path = typer.Option(Path("."), "--root", help="Folder for datasets/, checkpoints/ and saliency/ (on a "
                                                       "cluster: a folder every node sees)."),
    executor: str = typer.Option("local", "--executor",
                                 help="local (this machine: --workers processes) or ray (every job a Ray task; "
                                      "needs pip install 'tarp[ray]')."),
    address: Optional[str] = typer.Option(None, "--address",
                                          help="The Ray cluster for --executor ray: auto or HOST:PORT (default: a "
                                               "local Ray instance started and stopped by this command)."),
    device: str = typer.Option("cpu", "--device", help="Where every run computes: cpu, cuda[:N] or auto (CUDA "
                                                      "when torch sees it; on Ray: on each worker's node)."),
    gpus_per_job: Optional[float] = typer.Option(None, "--gpus-per-job", min=0,
                                                 help="For --executor ray: the GPUs each job asks for (default 1 "
                                                      "with --device cuda, else 0; 0.25 packs four jobs on a GPU)."),
    as_json: bool = typer.Option(False, "--json", help="Print every job's outcome as JSON."),
):
    """Run a recipe: every collection, pretraining, transfer and probe its figure needs.

    Runs the store already holds completed with the same config and seed are reused, so an interrupted
    recipe resumes where it stopped when run again. Every run is tagged with the recipe; see the figure
    with: tarp report --recipe <name>.
    """
    from tarp_core.recipes import load_recipe, run_recipe

    recipe = load_recipe(name)
    store = get_store()
    # Ray's driver prints its workers' troubles to stdout; stdout is for the result (--json) alone.
    with rich_progress("steps") as progress, contextlib.redirect_stdout(sys.stderr):
        result = run_recipe(recipe, scale, store, workers=workers, threads=threads, root=root, progress=progress,
                            log=lambda line: console.print(escape(line), highlight=False), executor=executor,
                            address=address, device=device, gpus_per_job=gpus_per_job)
    counts = result.counts()
    if as_json:
        typer.echo(json.dumps({"recipe": recipe.name, "scale": scale, "counts": counts,
                               "jobs": [{"key": j.key, "stage": j.stage, "status": j.status, "run_id": j.run_id,
                                         "seconds": round(j.seconds, 1), "error": j.error} for j in result.jobs]},
                              indent=2))
    else:
        console.print(", ".join(f"{n} {status}" for status, n in sorted(counts.items())))
        console.print(f"see the figure with: tarp report --recipe {recipe.name}")
    if result.failed:
        raise typer.Exit(1)
