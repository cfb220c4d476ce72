"""`tarp expert train`: state-based SAC experts for data collection."""

import json
from pathlib import Path
from typing import List, Optional

import typer

from tarp_cli.context import get_store
from tarp_cli.progress import console, rich_progress
from tarp_core.devices import DEVICE_HELP


def register(app: typer.Typer) -> None:
    expert_app = typer.Typer(help="Train and inspect the state-based SAC experts that collect data.",
                             no_args_is_help=True)
    expert_app.command("train")(train)
    expert_app.command("list")(list_experts)
    expert_app.command("eval")(evaluate)
    app.add_typer(expert_app, name="expert")


def train(
    env: str = typer.Option("dmc", "--env", help="Task suite."),
    task: str = typer.Option(..., "--task", help="Task to train, or several comma-separated (one process each is faster)."),
    steps: Optional[int] = typer.Option(None, "--steps", help="Agent steps (default from the expert preset)."),
    seed: int = typer.Option(0, "--seed"),
    out: Optional[Path] = typer.Option(None, "--out", help="Folder for the weights (default: the package's shipped weights folder)."),
    set_: List[str] = typer.Option([], "--set", help="Override a hyperparameter, key=value (repeatable)."),
    stop_at: Optional[float] = typer.Option(None, "--stop-at", help="Stop once every task's evaluated return reaches this."),
    threads: int = typer.Option(1, "--threads", min=1, help="Torch threads (1: fast on a busy machine too)."),
    device: str = typer.Option("cpu", "--device", help=DEVICE_HELP),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace existing weights even by a worse expert."),
    state: Optional[Path] = typer.Option(None, "--state", help="Training-state folder (each task's resume checkpoint, "
                                         "saved at every evaluation); one written by an unfinished run of this store with "
                                         "the same settings continues that run, one of any other run is refused (default "
                                         "checkpoints/expert-<env>-<tasks>-seed<seed>/, or a fresh folder beside it when "
                                         "that is another run's)."),
    as_json: bool = typer.Option(False, "--json", help="Print the result as JSON."),
):
    """Train a state-based SAC expert per task; keeps the best evaluated actor (mean of eval episodes)."""
    from tarp_core.hyperparameters import parse_overrides
    from tarp_core.devices import resolve_device
    from tarp_core.envs import get_suite
    from tarp_core.runs import expert

    resolve_device(device)  # a missing GPU is refused before anything starts

    suite = get_suite(env)
    tasks = [suite.check_task(t.strip()) for t in task.split(",") if t.strip()]
    overrides = parse_overrides(set_)
    if steps is not None:
        overrides["steps"] = steps
    if stop_at is not None:
        overrides["stop_at_return"] = stop_at
    spec = expert.ExpertSpec(env, tuple(tasks), seed=seed, overrides=overrides,
                             out=None if out is None else str(out), state=None if state is None else str(state),
                             overwrite=overwrite, threads=threads, device=device)
    store = get_store()
    with rich_progress("steps") as progress:
        outcome = expert.run(spec, store, progress)
    result = outcome.result
    if as_json:
        typer.echo(json.dumps({"run_id": outcome.run_id, "experts": result}, indent=2))
    else:
        for t, info in result.items():
            console.print(f"{env}/{t}: eval return {info['eval_return']:.1f} at {info['agent_steps']} agent steps "
                          f"-> {info['path']}")
        console.print(f"run {outcome.run_id}")


def list_experts(as_json: bool = typer.Option(False, "--json")):
    """The shipped expert weights and their recorded evaluation returns."""
    from tarp_core.policies.expert import WEIGHTS_DIR, load_expert_file

    rows = []
    for path in sorted(WEIGHTS_DIR.glob("*.pt")):
        policy = load_expert_file(path)
        rows.append({"file": path.name, "eval_return": policy.eval_return})
    if as_json:
        typer.echo(json.dumps(rows, indent=2))
    else:
        for row in rows:
            typer.echo(f"{row['file']}: eval return {row['eval_return']:.1f}")


def evaluate(
    env: str = typer.Option("dmc", "--env", help="Task suite."),
    task: str = typer.Option(..., "--task", help="Task, or several comma-separated."),
    episodes: int = typer.Option(10, "--episodes", help="Evaluation episodes."),
    seed: int = typer.Option(12345, "--seed"),
    as_json: bool = typer.Option(False, "--json"),
):
    """Mean episode return of the shipped expert on fresh episodes (no distractors needed: it reads the state).

    Each task is recorded in the store as an expert run (method eval): the fixed reference that
    tarp report divides a task's scores by (--normalise-by expert).
    """
    from tarp_core.envs import get_suite
    from tarp_core.runs import expert

    suite = get_suite(env)
    tasks = [suite.check_task(x.strip()) for x in task.split(",") if x.strip()]
    with rich_progress("episodes") as progress:
        rows = expert.evaluate(env, tasks, episodes=episodes, seed=seed, store=get_store(), progress=progress)
    if as_json:
        typer.echo(json.dumps(rows, indent=2))
    else:
        for r in rows:
            typer.echo(f"{env}/{r['task']}: mean return {r['mean_return']:.1f} +- {r['std_return']:.1f} "
                       f"(min {r['min_return']:.1f}) over {r['episodes']} episodes (run {r['run_id']})")
