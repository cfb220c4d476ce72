"""Report rows (one per method on a suite/task) and their csv, json, markdown and plain-cell forms.

Per row: seeds, the return at the last step all seeds reached (mean over seeds and a 95% Student-t
interval, stats.mean_ci), the area under the curve divided by its step span (so it reads as the
step-weighted mean return over training; same interval), and the common step span. Rows filled by
milestones.add_study_columns also carry the return at chosen env steps and the comparison with a
reference method; their fields follow FIELDS (study_fields) and their columns follow "env steps".
"""

import csv
import io
import json
import math
from collections import Counter
from dataclasses import asdict, dataclass, field
from typing import Optional, Sequence

from tarp_core.report.curves import COMPLETED, CurveGroup, align
from tarp_core.report.stats import mean_ci, normalised_auc

# Machine-readable field names (csv header, json keys), in order.
FIELDS = ("suite", "task", "method", "seeds", "first_step", "last_step",
          "return_last_mean", "return_last_ci_lo", "return_last_ci_hi",
          "auc_mean_return", "auc_mean_return_ci_lo", "auc_mean_return_ci_hi",
          "run_ids", "left_out")

# Column titles of the human-readable table (plain text and markdown).
RETURN_TITLE = "return @ last step (mean [95% CI])"
AUC_TITLE = "AUC / step span = mean return (mean [95% CI])"
TABLE_TITLES = ("suite", "task", "method", "seeds", RETURN_TITLE, AUC_TITLE, "env steps")
LEFT_OUT_TITLE = "runs left out"


def table_titles(metric: str = "eval/return") -> tuple:
    """The column titles, naming what the curves are: return, or success rate for eval/success."""
    if not metric.endswith("success"):
        return TABLE_TITLES
    return ("suite", "task", "method", "seeds", RETURN_TITLE.replace("return", "success rate"),
            AUC_TITLE.replace("mean return", "mean success rate"), "env steps")


@dataclass
class ReportRow:
    suite: str
    task: str
    method: str
    seeds: int
    first_step: Optional[int] = None
    last_step: Optional[int] = None
    return_last_mean: Optional[float] = None
    return_last_ci_lo: Optional[float] = None
    return_last_ci_hi: Optional[float] = None
    auc_mean_return: Optional[float] = None
    auc_mean_return_ci_lo: Optional[float] = None
    auc_mean_return_ci_hi: Optional[float] = None
    run_ids: list = field(default_factory=list)
    # status (or "no data") -> number of this group's runs that are not in the numbers
    left_out: dict = field(default_factory=dict)
    # --at and --reference (milestones.py); empty unless asked for
    at: list = field(default_factory=list)  # milestones.AtStep, one per requested step
    reference_method: Optional[str] = None
    ratio_above: float = 0.0  # the ratios to the reference are of the returns above this floor
    reference_final_step: Optional[int] = None
    reference_final_return: Optional[float] = None
    steps_to_reference: Optional[int] = None  # None: not reached (reached_reference False) or not measured
    reached_reference: Optional[bool] = None  # None: no reference curve on this task, or no curve here


def _num(x) -> Optional[float]:
    x = float(x)
    return None if math.isnan(x) else x


def _step(x):
    """Steps read back as ints when they are whole numbers (they are env step counts)."""
    x = float(x)
    return int(x) if x.is_integer() else x


def summarise(group: CurveGroup, confidence: float = 0.95) -> ReportRow:
    """One row for one method: statistics over the seeds' curves aligned on their common span."""
    left_out = dict(group.excluded)
    if group.no_data:
        left_out["no data"] = len(group.no_data)
    row = ReportRow(group.suite, group.task, group.label, seeds=len(group.curves),
                    run_ids=group.run_ids, left_out=left_out)
    aligned = align(group.curves)
    if aligned.grid.size == 0:
        return row  # no curves, or seeds whose step ranges do not overlap
    row.first_step, row.last_step = _step(aligned.grid[0]), _step(aligned.grid[-1])
    last = mean_ci(aligned.values[:, -1], confidence)
    aucs = [normalised_auc(aligned.grid, v) for v in aligned.values]
    auc = mean_ci(aucs, confidence)
    row.return_last_mean, row.return_last_ci_lo, row.return_last_ci_hi = map(_num, last)
    row.auc_mean_return, row.auc_mean_return_ci_lo, row.auc_mean_return_ci_hi = map(_num, auc)
    return row


def build_rows(groups: Sequence[CurveGroup], **kwargs) -> list:
    return [summarise(g, **kwargs) for g in groups]


def status_counts(groups: Sequence[CurveGroup]) -> Counter:
    """How many matching runs there are in each status, over all groups."""
    total = Counter()
    for g in groups:
        total.update(g.statuses)
    return total


def describe_status_counts(counts: Counter) -> str:
    """'9 completed, 2 running, 1 failed' (completed first, then by name)."""
    names = sorted(counts, key=lambda s: (s != COMPLETED, s))
    return ", ".join(f"{counts[s]} {s}" for s in names)


# --- human-readable cells ---

def fmt_ci(mean, lo, hi, digits: int = 1) -> str:
    if mean is None:
        return "-"
    if lo is None:
        return f"{mean:.{digits}f}"  # one seed: no interval
    return f"{mean:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def digits_for(values) -> int:
    """Decimals for a column of means: 3 when all lie within [-1, 1] (normalised scores, success
    rates: 0.059 must not print as 0.1), else 1 (returns)."""
    finite = [abs(v) for v in values if v is not None and math.isfinite(v)]
    return 3 if finite and max(finite) <= 1.0 else 1


def fmt_steps(x: Optional[float]) -> str:
    if x is None:
        return "-"
    return f"{int(x):,}" if float(x).is_integer() else f"{x:,.1f}"


def _fmt_left_out(left_out: dict) -> str:
    return ", ".join(f"{n} {s}" for s, n in sorted(left_out.items())) or "-"


def show_left_out(rows: Sequence[ReportRow]) -> bool:
    return any(r.left_out for r in rows)


def study_titles(rows: Sequence[ReportRow], metric: str = "eval/return") -> list:
    """Titles of the --at and --reference columns."""
    what = "success rate" if metric.endswith("success") else "return"
    reference = next((r.reference_method for r in rows if r.reference_method), None)
    floor = next((r.ratio_above for r in rows if r.reference_method), 0.0)
    gain = f"{what} above {floor:g}" if floor else what
    titles = []
    for i, step in enumerate(_at_steps(rows)):
        titles.append(f"{what} @ {step:,} (mean [95% CI], seeds reached)")
        if reference:
            titles.append(f"{gain} @ {step:,} / {reference}'s [95% CI]")
        if _has_spread(rows, i):
            titles.append(f"one evaluation's sd @ {step:,}")
    if reference:
        titles.append(f"env steps to {reference}'s final {what}")
    return titles


def _fmt_ratio(at) -> str:
    if at.ratio is None:
        return "-"
    if at.ratio_ci_lo is None:
        return f"{at.ratio:.2f}"
    return f"{at.ratio:.2f} [{at.ratio_ci_lo:.2f}, {at.ratio_ci_hi:.2f}]"


def _fmt_reached(r: ReportRow) -> str:
    if r.reached_reference is None:
        return "-"
    if r.reached_reference:
        return fmt_steps(r.steps_to_reference)
    return f"not reached by {fmt_steps(r.last_step)}"  # the end of the span all its seeds cover


def _has_spread(rows: Sequence[ReportRow], i: int) -> bool:
    """Whether any row has one evaluation's spread at its i-th --at step (runs that log eval/return_std)."""
    return any(len(r.at) > i and r.at[i].spread is not None for r in rows)


def study_cells(r: ReportRow, reference: bool, digits: int = 1, spreads: Sequence[bool] = ()) -> list:
    """The --at and --reference cells of a row; `spreads[i]`: the i-th step has a spread column."""
    cells = []
    for i, a in enumerate(r.at):
        cells.append(f"{fmt_ci(a.mean, a.ci_lo, a.ci_hi, digits)} ({a.seeds}/{a.seeds_total})")
        if reference:
            cells.append(_fmt_ratio(a))
        if i < len(spreads) and spreads[i]:
            cells.append("-" if a.spread is None else f"{a.spread:.{digits}f}")
    return cells + ([_fmt_reached(r)] if reference else [])


def table_cells(rows: Sequence[ReportRow], metric: str = "eval/return") -> tuple:
    """(titles, rows of strings) for a plain table: the study columns (--at, --reference) after the
    env steps when asked for; a 'runs left out' column only when any are."""
    extra = show_left_out(rows)
    reference = _has_reference(rows)
    titles = list(table_titles(metric)) + study_titles(rows, metric) + ([LEFT_OUT_TITLE] if extra else [])
    digits = digits_for([v for r in rows for v in (r.return_last_mean, r.auc_mean_return, *(a.mean for a in r.at))])
    spreads = [_has_spread(rows, i) for i in range(len(_at_steps(rows)))]
    body = []
    for r in rows:
        cells = [r.suite or "-", r.task or "-", r.method or "-", str(r.seeds),
                 fmt_ci(r.return_last_mean, r.return_last_ci_lo, r.return_last_ci_hi, digits),
                 fmt_ci(r.auc_mean_return, r.auc_mean_return_ci_lo, r.auc_mean_return_ci_hi, digits),
                 fmt_steps(r.last_step)] + study_cells(r, reference, digits, spreads)
        if extra:
            cells.append(_fmt_left_out(r.left_out))
        body.append(cells)
    return titles, body


def probe_cells(rows) -> tuple:
    """(titles, body, numeric columns) of the probe rows of analysis.py (probe_rows)."""
    def ci(r):
        bounds = "" if r.lo is None or not math.isfinite(r.lo) else f" [{r.lo:.3f}, {r.hi:.3f}]"
        return f"{r.mean:.3f}{bounds}"
    def level(value):
        return "-" if value is None else f"{value:.3f}"
    titles = ["suite", "method", "target", "metric", "seeds", "mean [95% CI]", "chance", "ceiling"]
    body = [[r.suite or "-", r.method, r.target, r.metric, str(r.seeds), ci(r), level(r.chance), level(r.ceiling)]
            for r in rows]
    return titles, body, {4, 5, 6, 7}


# --- machine-readable forms ---

REFERENCE_FIELDS = ("reference_method", "ratio_above", "reference_final_step", "reference_final_return",
                    "steps_to_reference", "reached_reference")


def _has_reference(rows: Sequence[ReportRow]) -> bool:
    return any(r.reference_method for r in rows)


def _at_steps(rows: Sequence[ReportRow]) -> list:
    return [a.step for a in rows[0].at] if rows else []


def study_fields(rows: Sequence[ReportRow]) -> list:
    """The --at and --reference field names these rows carry, in order (return_at_100000_mean, ...)."""
    names = []
    for i, step in enumerate(_at_steps(rows)):
        names += [f"return_at_{step}_{k}" for k in ("mean", "ci_lo", "ci_hi", "seeds", "seeds_total")]
        if _has_reference(rows):
            names += [f"ratio_at_{step}", f"ratio_at_{step}_ci_lo", f"ratio_at_{step}_ci_hi"]
        if _has_spread(rows, i):
            names.append(f"eval_sd_at_{step}")
    return names + (list(REFERENCE_FIELDS) if _has_reference(rows) else [])


def _study_record(row: ReportRow) -> dict:
    out = {}
    for a in row.at:
        out.update({f"return_at_{a.step}_mean": a.mean, f"return_at_{a.step}_ci_lo": a.ci_lo,
                    f"return_at_{a.step}_ci_hi": a.ci_hi, f"return_at_{a.step}_seeds": a.seeds,
                    f"return_at_{a.step}_seeds_total": a.seeds_total, f"ratio_at_{a.step}": a.ratio,
                    f"ratio_at_{a.step}_ci_lo": a.ratio_ci_lo, f"ratio_at_{a.step}_ci_hi": a.ratio_ci_hi,
                    f"eval_sd_at_{a.step}": a.spread})
    out.update({k: getattr(row, k) for k in REFERENCE_FIELDS})
    return out


def record_fields(rows: Sequence[ReportRow]) -> list:
    return list(FIELDS) + study_fields(rows)


def to_records(rows: Sequence[ReportRow]) -> list:
    """Rows as JSON-ready dicts (missing numbers are None): FIELDS, then the study fields."""
    fields = record_fields(rows)
    out = []
    for r in rows:
        full = {**asdict(r), **_study_record(r)}
        out.append({k: full[k] for k in fields})
    return out


def records_csv(records: Sequence[dict], fields: Sequence[str]) -> str:
    """CSV of JSON-ready records: lists joined by spaces, dicts as key=value, floats in full."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(fields)
    for rec in records:
        cells = []
        for k in fields:
            v = rec[k]
            if isinstance(v, list):
                v = " ".join(str(i) for i in v)
            elif isinstance(v, dict):
                v = " ".join(f"{str(s).replace(' ', '_')}={n}" for s, n in sorted(v.items()))
            cells.append("" if v is None else (repr(v) if isinstance(v, float) else v))
        writer.writerow(cells)
    return out.getvalue()


def markdown_table(titles: Sequence[str], body: Sequence[Sequence[str]], numeric=()) -> str:
    """A GitHub-flavoured pipe table; columns whose index is in `numeric` are right-aligned."""
    lines = ["| " + " | ".join(titles) + " |",
             "|" + "|".join("---:" if i in numeric else "---" for i in range(len(titles))) + "|"]
    lines += ["| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |" for cells in body]
    return "\n".join(lines) + "\n"


def numeric_columns(titles: Sequence[str]) -> set:
    """Right-aligned columns of the transfer table: everything after the method but the runs left out."""
    return {i for i, t in enumerate(titles) if i >= 3 and t != LEFT_OUT_TITLE}


def format_csv(rows: Sequence[ReportRow]) -> str:
    return records_csv(to_records(rows), record_fields(rows))


def format_json(rows: Sequence[ReportRow], **extra) -> str:
    """A JSON object: `rows` plus whatever else the caller adds (filters, status counts, plots)."""
    return json.dumps({**extra, "rows": to_records(rows)}, indent=2, sort_keys=False)


def format_markdown(rows: Sequence[ReportRow], metric: str = "eval/return") -> str:
    """A GitHub-flavoured pipe table, ready to paste into docs/results.md."""
    titles, body = table_cells(rows, metric)
    return markdown_table(titles, body, numeric_columns(titles))
