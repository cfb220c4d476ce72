"""Rich progress bars for the core's `progress(phase, done, total, **fields)` callbacks."""

from contextlib import contextmanager

from rich.console import Console
from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,
                           TimeElapsedColumn, TimeRemainingColumn)

console = Console(stderr=True)


@contextmanager
def rich_progress(unit: str = "steps"):
    """Yields a ProgressFn that draws one bar per phase with rate, ETA and the reported fields."""
    bars = Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[rate]}"),
        TimeElapsedColumn(),
        TextColumn("eta"),
        TimeRemainingColumn(),
        TextColumn("{task.fields[extra]}"),
        console=console,
        transient=False,
    )
    tasks = {}

    def report(phase, done, total=None, **fields):
        if phase not in tasks:
            tasks[phase] = bars.add_task(phase, total=total, rate="", extra="")
        task_id = tasks[phase]
        task = bars.tasks[task_id] if task_id < len(bars.tasks) else None
        speed = task.speed if task is not None else None
        rate = f"{speed:,.0f} {unit}/s" if speed else ""
        extra = " ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in fields.items())
        bars.update(task_id, completed=done, total=total, rate=rate, extra=extra)

    with bars:
        yield report
