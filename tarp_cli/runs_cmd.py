"""`tarp runs list` and `tarp runs show`: what the experiment store holds."""

import json
from datetime import datetime, timezone
from typing import Optional

import typer
from rich import box
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from tarp_cli.context import get_store

runs_app = typer.Typer(help="Inspect the runs recorded in the experiment store (--db).",
                       no_args_is_help=True)
console = Console()

LIST_COLUMNS = ("id", "kind", "method", "suite", "task", "seed", "status", "started", "duration",
                "parent")
STATUS_STYLE = {"running": "cyan", "completed": "green", "failed": "red", "interrupted": "yellow",
                "abandoned": "magenta"}


def register(app: typer.Typer) -> None:
    app.add_typer(runs_app, name="runs")


@runs_app.command("list")
def list_command(
    kind: Optional[str] = typer.Option(None, "--kind", help="collect, expert, pretrain, transfer or probe."),
    suite: Optional[str] = typer.Option(None, "--suite", help="Only runs on this suite, e.g. dmc."),
    task: Optional[str] = typer.Option(None, "--task", help="Only runs on this task, e.g. run."),
    method: Optional[str] = typer.Option(None, "--method", help="Only runs of this method, e.g. atc."),
    status: Optional[str] = typer.Option(None, "--status",
                                         help="running, completed, failed, interrupted or abandoned "
                                              "(recorded running, but its heartbeat stopped)."),
    parent: Optional[int] = typer.Option(None, "--parent", help="Only runs derived from this run id."),
    as_json: bool = typer.Option(False, "--json", help="Print a JSON list of runs (all fields)."),
):
    """List runs, oldest first: id, kind, method, suite, task, seed, status, start, duration, parent."""
    store = get_store(read_only=True)
    runs = store.list_runs(kind=kind, suite=suite, task=task, method=method, status=status,
                           parent_id=parent)
    if as_json:
        typer.echo(json.dumps([run.to_json() for run in runs], indent=2))
        return
    if not runs:
        filtered = any(value is not None for value in (kind, suite, task, method, status, parent))
        console.print(f"no runs{' match these filters' if filtered else ''} in {escape(store.display_url)}")
        return
    rows = [(str(run.id), run.kind, _text(run.method), _text(run.suite), _text(run.task),
             _text(run.seed), run.status, _when_short(run.started_at), format_duration(run.duration_s),
             _text(run.parent_id)) for run in runs]
    # One line per run even in an 80-column pipe (like `docker ps`): no borders, no
    # wrapping, and only the free-text columns (method, task, started) may be shortened.
    console.print(f"runs in {escape(store.display_url)}")
    table = Table(box=None, padding=(0, 1, 0, 0), pad_edge=False, header_style="bold underline")
    for index, name in enumerate(LIST_COLUMNS):
        keep = name not in ("method", "task", "started")
        width = max(len(name), *(len(row[index]) for row in rows)) if keep else None
        table.add_column(name, no_wrap=True, overflow="ellipsis", min_width=width,
                         justify="right" if name in ("id", "seed", "duration", "parent") else "left")
    for row in rows:
        table.add_row(*row[:6], _status(row[6]), *row[7:])
    console.print(table)


@runs_app.command("show")
def show_command(
    run_id: int = typer.Argument(..., help="The run's id (see `tarp runs list`)."),
    as_json: bool = typer.Option(False, "--json", help="Print the run, its last metrics, datasets "
                                                       "and artifacts as one JSON object."),
):
    """Show one run: every field, its config, the last value of each metric, datasets and artifacts."""
    store = get_store(read_only=True)
    run = store.get_run(run_id)  # BadInput (exit 2) for an unknown id
    last = store.last_metrics(run_id)
    datasets = store.run_datasets(run_id)
    artifacts = store.artifacts(run_id)
    children = [child.id for child in store.list_runs(parent_id=run_id)]
    if as_json:
        typer.echo(json.dumps({
            "run": run.to_json(),
            "metrics": {key: {"step": row.step, "value": row.value} for key, row in last.items()},
            "datasets": [dataset.to_json() for dataset in datasets],
            "artifacts": [artifact.to_json() for artifact in artifacts],
            "children": children,
        }, indent=2))
        return

    fields = Table.grid(padding=(0, 2))
    fields.add_column(style="bold")
    fields.add_column(overflow="fold")
    rows = [("id", run.id), ("kind", run.kind), ("method", run.method), ("suite", run.suite),
            ("task", run.task), ("seed", run.seed), ("status", None), ("error", run.error),
            ("created", _when(run.created_at, seconds=True)),
            ("started", _when(run.started_at, seconds=True)),
            ("ended", _when(run.ended_at, seconds=True)), ("duration", format_duration(run.duration_s)),
            ("heartbeat", _heartbeat(run)), ("host", run.host),
            ("code version", run.code_version), ("parent run", run.parent_id),
            ("derived runs", ", ".join(map(str, children)) or None),
            ("checkpoint", run.checkpoint_path)]
    for name, value in rows:
        fields.add_row(name, _status(run.status) if name == "status" else _text(value))
    console.print(f"[bold]run {run.id}[/bold]")
    console.print(fields)
    if run.config:
        console.print("\n[bold]config[/bold]")
        config = Table.grid(padding=(0, 2))
        config.add_column(style="cyan")
        config.add_column(overflow="fold")
        for key, value in run.config.items():
            config.add_row(_text(key), _text(value if isinstance(value, str) else json.dumps(value)))
        console.print(config)
    else:
        console.print("\n[bold]config[/bold]: empty")

    _section("metrics", [("key", "left"), ("step", "right"), ("value", "right")],
             [(_text(key), str(row.step), f"{row.value:.6g}") for key, row in last.items()],
             title_note=" (last value of each key)", empty="none logged")
    _section("datasets used", [(name, "fold") for name in
                              ("id", "suite", "task", "policy", "episodes", "steps", "path")],
             [tuple(_text(v) for v in (d.id, d.suite, d.task, d.policy, d.episodes, d.steps, d.path))
              for d in datasets])
    _section("artifacts", [("kind", "fold"), ("path", "fold")],
             [(_text(a.kind), _text(a.path)) for a in artifacts])


def _section(title, columns, rows, title_note="", empty="none"):
    """A titled table of `rows` for `runs show`, or "title: none". A column is (name, justify) or
    (name, "fold"): folded cells wrap, so a long path is never cut."""
    if not rows:
        console.print(f"\n[bold]{title}[/bold]: {empty}")
        return
    console.print(f"\n[bold]{title}[/bold]{title_note}")
    table = Table(box=box.SIMPLE_HEAD, pad_edge=False)
    for name, style in columns:
        if style == "fold":
            table.add_column(name, overflow="fold")
        else:
            table.add_column(name, justify=style)
    for row in rows:
        table.add_row(*row)
    console.print(table)


def format_duration(seconds: Optional[float]) -> str:
    """Compact duration: 42s, 3m05s, 2h07m, 3d04h."""
    if seconds is None:
        return "-"
    seconds = int(round(seconds))
    if seconds < 60:
        return f"{seconds}s"
    minutes, seconds = divmod(seconds, 60)
    if minutes < 60:
        return f"{minutes}m{seconds:02d}s"
    hours, minutes = divmod(minutes, 60)
    if hours < 24:
        return f"{hours}h{minutes:02d}m"
    days, hours = divmod(hours, 24)
    return f"{days}d{hours:02d}h"


def _when(moment: Optional[datetime], seconds: bool = False) -> str:
    """A timestamp in the local time zone."""
    if moment is None:
        return "-"
    return moment.astimezone().strftime("%Y-%m-%d %H:%M:%S" if seconds else "%Y-%m-%d %H:%M")


def _heartbeat(run) -> str:
    """The last heartbeat; for a running or abandoned run also how long ago (a dead process stops
    beating)."""
    text = _when(run.heartbeat_at, seconds=True)
    if run.status in ("running", "abandoned") and run.heartbeat_at is not None:
        age = (datetime.now(timezone.utc) - run.heartbeat_at).total_seconds()
        text += f" ({format_duration(age)} ago)"
    return text


def _when_short(moment: Optional[datetime]) -> str:
    """Month-day hour:minute this year, the date otherwise (local time)."""
    if moment is None:
        return "-"
    local = moment.astimezone()
    return local.strftime("%m-%d %H:%M" if local.year == datetime.now().year else "%Y-%m-%d")


def _status(status: str) -> str:
    style = STATUS_STYLE.get(status)
    return f"[{style}]{status}[/{style}]" if style else status


def _text(value) -> str:
    """A plain value for a rich table cell (markup in it shown literally)."""
    return "-" if value is None else escape(str(value))


@runs_app.command("backup")
def backup_command(
    dest: str = typer.Argument(..., help="The file to write, e.g. docs/studies/walker-study.db."),
    force: bool = typer.Option(False, "--force", help="Overwrite DEST if it exists."),
    as_json: bool = typer.Option(False, "--json", help="Print the copy's path and counts as JSON."),
):
    """Copy an SQLite store (--db) to DEST while runs may be writing to it: one consistent file of every
    run, metric, tag and dataset record, to share a study (tarp report --db sqlite:///DEST reads it).
    Datasets and checkpoints are not copied: a recipe run against the copy makes the files it misses again."""
    from tarp_core.store import Store
    from tarp_core.store.backup import backup_sqlite_store

    store = get_store(read_only=True)
    path = backup_sqlite_store(store.url, dest, force=force)
    copy = Store(f"sqlite:///{path.resolve()}", read_only=True)  # the copy stays one file, in DELETE mode
    runs = copy.list_runs()
    summary = {"path": str(path), "runs": len(runs), "completed": sum(r.status == "completed" for r in runs),
               "bytes": path.stat().st_size}
    if as_json:
        typer.echo(json.dumps(summary))
        return
    console.print(f"{escape(str(path))}: {summary['runs']} runs ({summary['completed']} completed), "
                  f"{summary['bytes'] / 1e6:.1f} MB")
