"""`tarp report --table cost`: wall time and throughput per run kind, so a user can plan a study.

One row per (kind, method, size): the kind is the run's kind, probes split by target
("probe (state)", "probe (saliency)"); the method is the transfer table's label for transfers
("tarp-bc (finetuned)"), the encoder's method for pretraining and probes, the policy for
collections (a checkpoint policy by its file's name, as the dataset file names it); the size is the
config's "size" where the run recorded one.

Per row: runs, the median and total of their wall seconds, and the processes they ran in (a transfer
trains its seeds as members of one process, so its runs overlap in time): the processes' wall seconds
are the union of the intervals of their runs, the machine time the row took. A run's wall seconds are
its working spans (`working_spans`): from start to end, less the time it lay stopped between an
interruption and its resume (a resumed run keeps its first start time), found as a gap in its
logging longer than STOP_GAP_S and than STOP_GAP_FACTOR times its usual gap.
Throughput, where a run records its step count: env steps/s for transfers (the last step it logged),
agent steps/s for collections (the transitions of its episodes; an agent step is action_repeat env
steps), steps/s for pretraining, probes and experts (the last step logged); the median over runs of
steps / wall seconds, and steps / process seconds.

Completed runs only, unless include_incomplete (failed and interrupted runs then count too). Runs
without an end time (running, abandoned) are left out and counted.
"""

import json
from collections import Counter, defaultdict
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from typing import Optional, Sequence

import numpy as np

from tarp_core.data.datasets import policy_name
from tarp_core.errors import BadInput
from tarp_core.report.curves import run_label
from tarp_core.report.style import label_key
from tarp_core.report.tables import markdown_table, records_csv

COMPLETED = "completed"
ENDED = ("completed", "failed", "interrupted")
EPISODE_STEPS_KEY = "episode/steps"  # what a collect run logs per episode
EXPERT_EVAL_METHOD = "eval"          # expert evaluation runs log per episode, not per step
KIND_ORDER = ("collect", "expert", "pretrain", "transfer", "probe")
# kind -> the unit of its step count
STEP_UNITS = {"transfer": "env steps", "collect": "agent steps", "pretrain": "steps", "probe": "steps",
              "expert": "steps"}

# A run that logs nothing for longer than both of these lay stopped (interrupted, then resumed later):
# every run logs far more often while it works (transfers every log_every agent steps, pretraining
# every log step), and a stop between sessions lasts from minutes to days.
STOP_GAP_S = 600.0
STOP_GAP_FACTOR = 10.0  # times the run's median gap between log times

FIELDS = ("kind", "method", "size", "runs", "wall_median_s", "wall_total_s", "processes", "process_wall_s",
          "step_unit", "steps_median", "throughput_median", "throughput_per_process", "run_ids", "left_out")


@dataclass
class CostRow:
    kind: str
    method: str
    size: Optional[str]
    runs: int
    wall_median_s: Optional[float]  # None: every run of the row was left out
    wall_total_s: float
    processes: int
    process_wall_s: float
    step_unit: Optional[str] = None
    steps_median: Optional[float] = None       # over the runs that record a step count
    throughput_median: Optional[float] = None  # median over runs of steps / wall s
    throughput_per_process: Optional[float] = None  # all their steps / their processes' wall s
    run_ids: list = field(default_factory=list)
    left_out: dict = field(default_factory=dict)  # status -> runs not in the numbers (no end time, or not completed)


def row_kind(run) -> str:
    target = run.config.get("target") if run.kind == "probe" else None
    return f"probe ({target})" if target else run.kind


def row_method(run) -> str:
    if run.kind == "transfer":
        return run_label(run.method or "-", run.config)
    if run.kind == "collect" and (run.method or "").startswith("checkpoint:"):
        return policy_name(run.method)  # the checkpoint's file, not its absolute path, names the row
    return run.method or "-"


def step_count(run, metrics) -> Optional[float]:
    """The steps the run did in its unit (STEP_UNITS), from its metric rows, or None when it records none."""
    if run.kind == "collect":
        episodes = [m.value for m in metrics if m.key == EPISODE_STEPS_KEY]
        return float(sum(episodes)) if episodes else None
    if run.kind not in STEP_UNITS or (run.kind == "expert" and run.method == EXPERT_EVAL_METHOD):
        return None
    top = max((m.step for m in metrics), default=0)
    return float(top) if top > 0 else None  # saliency runs log everything at step 0


def working_spans(run, log_times) -> list:
    """The (start, end) datetimes a run worked: its start to its end, cut where its logging stops for
    longer than STOP_GAP_S and than STOP_GAP_FACTOR times its median gap. `log_times` are its metrics'
    wall times (seconds); those outside its start and end (another host's clock) are left out."""
    start, end = run.started_at.timestamp(), run.ended_at.timestamp()
    points = sorted({start, end, *(t for t in log_times if start <= t <= end)})
    gaps = np.diff(points)
    usual = float(np.median(gaps)) if gaps.size else 0.0
    limit = max(STOP_GAP_S, STOP_GAP_FACTOR * usual)
    spans, first = [], points[0]
    for a, b in zip(points[:-1], points[1:]):
        if b - a > limit:
            spans.append((first, a))
            first = b
    spans.append((first, points[-1]))
    return [(datetime.fromtimestamp(a, timezone.utc), datetime.fromtimestamp(b, timezone.utc)) for a, b in spans]


def union_seconds(intervals) -> float:
    """Length of the union of (start, end) datetime intervals, in seconds."""
    total, end = 0.0, None
    for a, b in sorted(intervals):
        if end is None or a > end:
            total += (b - a).total_seconds()
            end = b
        elif b > end:
            total += (b - end).total_seconds()
            end = b
    return total


def select_runs(store, suite: Optional[str] = None, task: Optional[str] = None,
                run_ids: Optional[Sequence[int]] = None) -> list:
    """Runs of every kind matching the filters; `task` keeps the runs on that task and those of kinds
    that record no task (pretraining, probes), which serve every task."""
    runs = store.list_runs(suite=suite, ids=list(run_ids) if run_ids is not None else None)
    return [r for r in runs if task is None or r.task is None or r.task == task]


def cost_rows(store, suite: Optional[str] = None, task: Optional[str] = None,
              run_ids: Optional[Sequence[int]] = None, include_incomplete: bool = False) -> list:
    """The cost rows of the selected runs, by kind (in pipeline order), then method and size.
    BadInput when no run matches, or none of the matching ones has an end time."""
    runs = select_runs(store, suite, task, run_ids)
    if not runs:
        raise BadInput("no runs match " + _describe(suite, task, run_ids))
    groups = defaultdict(list)
    left_out = defaultdict(Counter)
    for run in runs:
        key = (row_kind(run), row_method(run), run.config.get("size"))
        wanted = ENDED if include_incomplete else (COMPLETED,)
        if run.started_at is None or run.ended_at is None or run.status not in wanted:
            left_out[key][run.status] += 1  # running and abandoned runs have no end time
        else:
            groups[key].append(run)
    if not groups:
        hint = "" if include_incomplete else "; --include-incomplete also counts failed and interrupted runs"
        counts = Counter(r.status for r in runs)
        raise BadInput(f"no finished runs to time among {_describe(suite, task, run_ids)} ("
                       + ", ".join(f"{n} {s}" for s, n in sorted(counts.items())) + f"){hint}")
    # A (kind, method, size) whose runs are all left out keeps its row, with nothing timed.
    rows = [_row(store, key, groups.get(key, []), left_out.get(key, {})) for key in set(groups) | set(left_out)]
    return sorted(rows, key=_order)


def _order(row: CostRow) -> tuple:
    kind = row.kind.split(" ")[0]
    rank = KIND_ORDER.index(kind) if kind in KIND_ORDER else len(KIND_ORDER)
    return rank, row.kind, label_key(row.method), str(row.size or "")


def _process(run) -> tuple:
    """The process a run (last) ran in; a run without a recorded pid counts as its own."""
    return (run.host, run.pid) if run.pid is not None else ("run", run.id)


def _row(store, key, runs, left_out) -> CostRow:
    kind, method, size = key
    metrics = {r.id: store.metrics(r.id) for r in runs}  # read once: for the spans and the step count
    spans = {r.id: working_spans(r, [m.wall_time for m in metrics[r.id]]) for r in runs}
    walls = [sum((b - a).total_seconds() for a, b in spans[r.id]) for r in runs]
    by_process = defaultdict(list)
    for r in runs:
        by_process[_process(r)].extend(spans[r.id])
    row = CostRow(kind, method, size, runs=len(runs),
                  wall_median_s=float(np.median(walls)) if walls else None, wall_total_s=float(np.sum(walls)),
                  processes=len(by_process), process_wall_s=sum(union_seconds(v) for v in by_process.values()),
                  run_ids=[r.id for r in runs], left_out=dict(left_out))
    counted = [(r, s, w) for r, w in zip(runs, walls) if (s := step_count(r, metrics[r.id])) is not None]
    if counted:
        row.step_unit = STEP_UNITS[runs[0].kind]
        row.steps_median = float(np.median([s for _, s, _ in counted]))
        rates = [s / w for _, s, w in counted if w > 0]
        row.throughput_median = float(np.median(rates)) if rates else None
        procs = defaultdict(list)
        for r, _, _ in counted:
            procs[_process(r)].extend(spans[r.id])
        seconds = sum(union_seconds(v) for v in procs.values())
        row.throughput_per_process = sum(s for _, s, _ in counted) / seconds if seconds > 0 else None
    return row


def _describe(suite, task, run_ids) -> str:
    parts = [f"suite={suite}" if suite else None, f"task={task}" if task else None,
             "runs=" + ",".join(map(str, run_ids)) if run_ids else None]
    return " ".join(p for p in parts if p) or "the store (it has no runs)"


# --- forms ---

def to_records(rows: Sequence[CostRow]) -> list:
    return [{k: asdict(r)[k] for k in FIELDS} for r in rows]


def _fmt_s(x: Optional[float]) -> str:
    if x is None:
        return "-"
    if x >= 3600:
        return f"{x / 3600:.2f} h"
    return f"{x / 60:.1f} min" if x >= 60 else f"{x:.1f} s"


def _fmt_num(x: Optional[float]) -> str:
    return "-" if x is None else f"{x:,.0f}" if x >= 100 else f"{x:,.1f}"


def cost_cells(rows: Sequence[CostRow]) -> tuple:
    """(titles, rows of strings, numeric column indices) of the plain table."""
    titles = ["kind", "method", "size", "runs", "median wall", "total wall", "processes", "process wall",
              "step unit", "median steps", "steps/s, median run", "steps/s per process"]
    left = any(r.left_out for r in rows)
    titles += ["runs left out"] if left else []
    body = []
    for r in rows:
        cells = [r.kind, r.method, r.size or "-", str(r.runs), _fmt_s(r.wall_median_s), _fmt_s(r.wall_total_s),
                 str(r.processes), _fmt_s(r.process_wall_s), r.step_unit or "-", _fmt_num(r.steps_median),
                 _fmt_num(r.throughput_median), _fmt_num(r.throughput_per_process)]
        if left:
            cells.append(", ".join(f"{n} {s}" for s, n in sorted(r.left_out.items())) or "-")
        body.append(cells)
    return titles, body, {3, 4, 5, 6, 7, 9, 10, 11}


def format_cost_csv(rows: Sequence[CostRow]) -> str:
    return records_csv(to_records(rows), FIELDS)


def format_cost_json(rows: Sequence[CostRow], **extra) -> str:
    return json.dumps({**extra, "rows": to_records(rows)}, indent=2)


def format_cost_markdown(rows: Sequence[CostRow]) -> str:
    return markdown_table(*cost_cells(rows))
