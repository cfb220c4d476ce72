"""Progress for the core's `progress(phase, done, total, **fields)` callbacks: rich bars on a terminal, plain
lines in a log file, CI or under nohup (at most one per phase every TARP_PROGRESS_EVERY_S, 15 s by default,
and one at the end: done/total, rate, ETA and the reported fields)."""

import os
import sys
import time
from contextlib import contextmanager

from rich.console import Console
from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,
                           TimeElapsedColumn, TimeRemainingColumn)

console = Console(stderr=True)


def _fields(fields) -> str:
    return " ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in fields.items())


def _clock(seconds: float) -> str:
    seconds = int(max(seconds, 0))
    return f"{seconds // 3600}:{seconds % 3600 // 60:02d}:{seconds % 60:02d}"


@contextmanager
def plain_progress(unit: str = "steps", every_s: float = None):
    """Yields a ProgressFn that prints a plain line per phase at most every `every_s` seconds and at its end."""
    every_s = float(os.environ.get("TARP_PROGRESS_EVERY_S", 15.0)) if every_s is None else every_s
    seen = {}  # phase -> (start time, done at start, time of the last line, ended)

    def report(phase, done, total=None, **fields):
        now = time.monotonic()
        start, first, last, ended = seen.get(phase, (now, done, None, False))
        finished = total is not None and done >= total
        if ended or not (finished or last is None or now - last >= every_s):
            seen.setdefault(phase, (start, first, last, ended))
            return
        rate = (done - first) / (now - start) if now > start and done > first else None
        parts = [f"{phase}: {done:,}" + (f"/{total:,} ({100 * done / total:.0f}%)" if total else "")]
        if rate:
            parts.append(f"{rate:,.1f} {unit}/s")
            if total and not finished:
                parts.append(f"eta {_clock((total - done) / rate)}")
        parts.append(f"elapsed {_clock(now - start)}")
        if fields:
            parts.append(_fields(fields))
        print(", ".join(parts), file=sys.stderr, flush=True)
        seen[phase] = (start, first, now, finished)

    yield report


@contextmanager
def rich_progress(unit: str = "steps"):
    """Yields a ProgressFn that draws one bar per phase with rate, ETA and the reported fields, or, where
    stderr is not a terminal (a log file), `plain_progress`'s lines."""
    if not console.is_terminal:
        with plain_progress(unit) as report:
            yield report
        return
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
        extra = _fields(fields)
        bars.update(task_id, completed=done, total=total, rate=rate, extra=extra)

    with bars:
        yield report
