"""`tarp expert train`: state-based SAC experts for data collection."""

import json
from pathlib import Path
from typing import List, Optional

import typer

from tarp_cli.context import get_store
from tarp_cli.progress import console, rich_progress


def register(app: typer.Typer) -> None:
    expert_app = typer.Typer(help="Train and inspect the state-based SAC experts that collect data.",
                             no_args_is_help=True)
    expert_app.command("train")(train)
    expert_app.command("list")(list_experts)
    app.add_typer(expert_app, name="expert")


def train(
    env: str = typer.Option("dmc", "--env", help="Task suite."),
    task: str = typer.Option(..., "--task", help="Task to train, or several comma-separated (one process each is faster)."),
    steps: Optional[int] = typer.Option(None, "--steps", help="Agent steps (default from the expert preset)."),
    seed: int = typer.Option(0, "--seed"),
    out: Optional[Path] = typer.Option(None, "--out", help="Folder for the weights (default: the package's shipped weights folder)."),
    set_: List[str] = typer.Option([], "--set", help="Override a hyperparameter, key=value (repeatable)."),
    threads: int = typer.Option(1, "--threads", help="Torch threads."),
    as_json: bool = typer.Option(False, "--json", help="Print the result as JSON."),
):
    """Train a state-based SAC expert per task; keeps the best evaluated actor (mean of eval episodes)."""
    from tarp_core.config import expert_config, parse_overrides
    from tarp_core.envs import get_suite
    from tarp_core.policies.expert import WEIGHTS_DIR
    from tarp_core.rl.expert_training import train_experts

    suite = get_suite(env)
    tasks = [suite.check_task(t.strip()) for t in task.split(",") if t.strip()]
    overrides = parse_overrides(set_)
    if steps is not None:
        overrides["steps"] = steps
    config = expert_config(overrides)
    out_dir = out or WEIGHTS_DIR
    store = get_store()
    with store.run(kind="expert", method="sac-state", suite=env, task=",".join(tasks), seed=seed,
                   config=config) as run, rich_progress("steps") as progress:
        result = train_experts(env, tasks, config, out_dir, seed=seed, run=run, progress=progress, threads=threads)
        for info in result.values():
            run.add_artifact("checkpoint", info["path"])
        run.update_config({"results": result})
    if as_json:
        typer.echo(json.dumps({"run_id": run.id, "experts": result}, indent=2))
    else:
        for t, info in result.items():
            console.print(f"{env}/{t}: eval return {info['eval_return']:.1f} at {info['agent_steps']} agent steps "
                          f"-> {info['path']}")
        console.print(f"run {run.id}")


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
