"""`tarp collect`: offline data, one HDF5 file per task, registered in the store."""

import json
from pathlib import Path
from typing import List, Optional

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from tarp_cli.context import get_store
from tarp_cli.progress import rich_progress
from tarp_core.errors import BadInput
from tarp_core.paths import DATASETS

console = Console()  # the summary goes to stdout; progress bars draw on stderr


def register(app: typer.Typer) -> None:
    app.command("collect")(collect_command)


def resolve_tasks(suite, tasks: Optional[str]) -> List[str]:
    """Comma-separated task names; the words `pretrain` and `target` stand for the suite's task sets."""
    if tasks is None or not tasks.strip():
        return list(suite.pretrain_tasks)
    out: List[str] = []
    for word in (t.strip() for t in tasks.split(",")):
        if not word:
            continue
        names = {"pretrain": suite.pretrain_tasks, "target": suite.target_tasks}.get(word, (word,))
        for name in names:
            suite.check_task(name)
            if name not in out:
                out.append(name)
    if not out:
        raise BadInput(f"--tasks names no task; accepted: {', '.join(suite.tasks)}, pretrain, target")
    return out


def format_size(size_bytes: int) -> str:
    for unit in ("B", "KB", "MB", "GB"):
        if size_bytes < 1024 or unit == "GB":
            return f"{size_bytes:.0f} {unit}" if unit == "B" else f"{size_bytes:.1f} {unit}"
        size_bytes /= 1024
    return ""


def collect_command(
    env: str = typer.Option("dmc", "--env", help="Task suite, e.g. dmc, or gym:<id> for a gymnasium env "
                                                 "(e.g. gym:Pendulum-v1; its one task is the id)."),
    tasks: Optional[str] = typer.Option(
        None, "--tasks", help="Comma-separated tasks, or `pretrain` / `target` for the suite's sets "
                              "(default: the pretrain tasks)."),
    episodes: int = typer.Option(20, "--episodes", min=1, help="Episodes per task."),
    policy: str = typer.Option("expert", "--policy",
                               help="Behaviour policy: expert, random, noisy:<std> or checkpoint:<path>."),
    workers: int = typer.Option(1, "--workers", min=1,
                                help="Collection processes per task (one render core each)."),
    seed: int = typer.Option(0, "--seed", help="Collection seed; episode i is reset with a seed derived from it."),
    distractors: str = typer.Option("images", "--distractors",
                                    help="Background distractors: images, davis:<dir>, noise or none, optionally "
                                         "with a difficulty: images@hard."),
    difficulty: Optional[str] = typer.Option(
        None, "--difficulty", help="Distracting Control difficulty (dmc, metaworld): easy, medium, hard or a number "
                                   "in [0, 1]; also moves the camera and shifts colours. Same as --distractors <spec>@<d>."),
    out: Path = typer.Option(Path(DATASETS), "--out",
                             help="Folder for the files (<out>/<suite>/<task>-<policy>.h5), or one "
                                  "file name ending in .h5 when collecting one task."),
    supervision: str = typer.Option("rewards", "--supervision",
                                    help="rewards, or demonstrations (the file keeps no rewards)."),
    resume: bool = typer.Option(False, "--resume",
                                help="Continue an interrupted collection (.partial file); skip finished files."),
    force: bool = typer.Option(False, "--force",
                               help="Overwrite existing files (the old file stays until the new one is complete)."),
    max_steps: Optional[int] = typer.Option(None, "--max-steps", min=1,
                                            help="Truncate episodes after this many agent steps (quick tests)."),
    set_: List[str] = typer.Option([], "--set", help="Env setting, key=value (repeatable): env.image_size, "
                                                     "env.frame_stack, env.action_repeat (default: the suite's)."),
    as_json: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
):
    """Collect offline episodes with a behaviour policy into one HDF5 dataset file per task.

    Each file is written as <file>.partial, one flushed episode at a time, and renamed when complete; an interrupted collection continues with --resume. Every file is recorded in the store with its checksum (see tarp datasets list).
    """
    from tarp_core.hyperparameters import parse_overrides
    from tarp_core.envs import ENV_OPTIONS, env_options, get_suite
    from tarp_core.envs.distractors import DistractorSpec
    from tarp_core.runs import collect

    options, other = env_options(parse_overrides(set_))
    if other:
        raise BadInput(f"tarp collect --set takes env settings ({', '.join(ENV_OPTIONS)}), not "
                       f"{', '.join(sorted(other))}")
    if resume and force:
        raise BadInput("--resume and --force exclude each other: keep the finished episodes or start over")
    distractors = str(DistractorSpec.parse(distractors).with_difficulty(difficulty))
    suite = get_suite(env)
    spec = collect.CollectSpec(env, tuple(resolve_tasks(suite, tasks)), policy=policy, episodes=episodes, seed=seed,
                               workers=workers, distractors=distractors, supervision=supervision,
                               max_steps=max_steps, env_options=options, out=str(out), resume=resume, force=force)
    collect.output_path(spec, spec.tasks[0])  # --out naming one file of several tasks is refused first
    store = get_store()
    with rich_progress("episodes") as progress:
        results = [outcome.result for outcome in collect.run(spec, store, progress)]

    if as_json:
        typer.echo(json.dumps([r.as_dict() for r in results], indent=2))
        return
    # The success column appears when the data carries the env's success flags (metaworld, driving).
    with_success = any(r.success_rate is not None for r in results)
    rows = [(r.task, str(r.path), str(r.episodes), str(r.steps),
             "-" if r.mean_return is None else f"{r.mean_return:.1f}")
            + (("-" if r.success_rate is None else f"{r.success_rate:.2f}",) if with_success else ())
            + (format_size(r.size_bytes),) for r in results]
    headers = ("task", "file", "episodes", "steps", "mean return") + (("success",) if with_success else ()) + ("size",)
    console.print(f"datasets ({env}, policy {escape(policy)}, supervision {supervision})")
    table = Table(box=None, padding=(0, 2, 0, 0), pad_edge=False, header_style="bold underline")
    for i, name in enumerate(headers):
        width = max(len(name), *(len(row[i]) for row in rows))
        table.add_column(name, justify="left" if i < 2 else "right", no_wrap=True, min_width=width)
    for row in rows:
        table.add_row(*(escape(cell) for cell in row))
    console.print(table)
    for r in results:
        if not r.collected:
            console.print(f"{r.task}: already complete, nothing collected (--force recollects it)")
