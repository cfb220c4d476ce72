"""`tarp demo`: the whole chain at tiny scale in a fresh directory."""

import json
import time
from pathlib import Path
from typing import Optional

import typer

from tarp_cli.progress import console, rich_progress
from tarp_core.errors import BadInput


def register(app: typer.Typer) -> None:
    app.command("demo")(demo)


def demo(
    directory: Path = typer.Option(Path("tarp-demo"), "--dir", help="Fresh folder for the demo's store, data, "
                                                                     "checkpoints and report."),
    episodes: int = typer.Option(4, "--episodes", help="Episodes per pretraining task."),
    max_steps: int = typer.Option(150, "--max-steps", help="Agent steps per collected episode."),
    pretrain_steps: int = typer.Option(400, "--pretrain-steps", help="Gradient steps per pretraining method."),
    transfer_steps: int = typer.Option(4000, "--transfer-steps", help="Environment steps per transfer run."),
    workers: int = typer.Option(2, "--workers", help="Collection worker processes."),
    force: bool = typer.Option(False, "--force", help="Reuse a non-empty --dir (its old runs stay in its store)."),
    study: Optional[Path] = typer.Option(None, "--study", help="The walker study's store to show at the end "
                                         "(default: docs/studies/walker-study.db of this tarp checkout)."),
):
    """Collect the three walker pretraining tasks, pretrain tarp-bc and atc, transfer each and scratch to
    `run`, and write the report PNG: the paper's comparison in miniature (a few minutes on 2 cores). Its
    4,000-step curves are noise by design; it ends with the answer at a telling budget, read back from the
    walker study's store (docs/studies/walker-study.db, the walker-study recipe at --scale medium)."""
    import torch

    from tarp_core.envs import get_suite
    from tarp_core.report import format_markdown, transfer_report, write_transfer_plots
    from tarp_core.runs import collect, pretrain, transfer
    from tarp_core.store import Store

    directory = directory.resolve()
    if directory.exists() and any(directory.iterdir()) and not force:
        raise BadInput(f"{directory} is not empty; pass --force to reuse it or --dir to pick another folder")
    directory.mkdir(parents=True, exist_ok=True)
    workspace = str(directory)  # every file (datasets/, checkpoints/, reports/) lands in the demo folder
    store = Store(f"sqlite:///{directory / 'runs.db'}")
    suite = get_suite("dmc")
    torch.set_num_threads(1)  # two threads stall whenever another job holds a core (docs/results.md)
    started = time.time()

    with rich_progress("steps") as progress:
        console.rule("1/4 collect expert data")
        data = collect.CollectSpec("dmc", suite.pretrain_tasks, policy="expert", episodes=episodes, workers=workers,
                                   max_steps=max_steps, resume=force, workspace=workspace)
        files = [str(outcome.result.path) for outcome in collect.run(data, store, progress)]
        console.rule("2/4 pretrain encoders")
        encoders = {}
        for method in ("tarp-bc", "atc"):
            spec = pretrain.PretrainSpec(method, suite="dmc", data=tuple(files),
                                         overrides={"steps": pretrain_steps, "checkpoint_every": pretrain_steps,
                                                    "log_every": 50}, workspace=workspace)
            encoders[method] = pretrain.run(spec, store, progress).run_id
        console.rule("3/4 transfer to run")
        overrides = {"steps": transfer_steps, "sac.initial_steps": 1000, "eval_every": transfer_steps // 4,
                     "eval_episodes": 1}
        for label, source in [*encoders.items(), ("scratch", "scratch")]:
            spec = transfer.TransferSpec("dmc", str(source), task=suite.target_tasks[0], seeds=(0,), size="small",
                                         overrides=overrides, workspace=workspace)
            transfer.run(spec, store, progress)
        console.rule("4/4 report")
        report = transfer_report(store, suite="dmc", task=suite.target_tasks[0])
        plots = write_transfer_plots(report, out=directory / "reports")

    # The result goes to stdout (progress and section rules draw on stderr).
    typer.echo(format_markdown(report.rows))
    typer.echo(json.dumps({"store": str(directory / "runs.db"), "datasets": files,
                           "plots": [str(p) for p in plots], "minutes": round((time.time() - started) / 60, 1)},
                          indent=2))
    typer.echo(f"explore: cd {directory} && tarp runs list")
    _show_study(study, directory)


def _show_study(study: Optional[Path], directory: Path) -> None:
    """The walker study's tables and figure, from a copy of its store (the checkout's file stays as it is)."""
    from tarp_core.report.study import PROBE_COMMAND, STUDY_COMMAND, repository_study_store, study_summary
    from tarp_core.store import Store
    from tarp_core.store.backup import backup_sqlite_store

    source = study or repository_study_store()
    console.rule("the answer at a telling budget: the walker study")
    if source is None or not Path(source).is_file():
        typer.echo(f"no study store at {source or 'docs/studies/walker-study.db'}: it comes with the tarp "
                   "repository (git clone), or make it: tarp experiment run walker-study --scale medium")
        return
    copy = backup_sqlite_store(f"sqlite:///{Path(source).resolve()}", directory / "walker-study.db", force=True)
    summary = study_summary(Store(f"sqlite:///{copy}"), directory / "reports" / "walker-study")
    typer.echo(f"\nThe walker study ({source}): {summary.completed} of its recipe's runs completed so far "
               "(walker run, images distractors, 50 expert episodes per task, 20,000 pretraining steps, "
               "SAC to 200,000 env steps).")
    if summary.transfer_table:
        typer.echo("\n" + summary.transfer_table)
    else:
        typer.echo("No transfer of the study has completed yet.")
    if summary.probe_table:
        typer.echo("\nWhat the encoders keep (probes on held-out run episodes):\n\n" + summary.probe_table)
    for plot in summary.plots:
        typer.echo(f"figure: {plot}")
    if summary.transfer_table:
        typer.echo(f"the same table: {STUDY_COMMAND}")
    if summary.probe_table:
        typer.echo(f"the probes: {PROBE_COMMAND}")
