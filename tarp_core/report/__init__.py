"""Reports from the experiment store: transfer learning curves, their statistics, plots and tables.

    report = transfer_report(store, suite="dmc", task="run")      # BadInput if nothing matches
    paths = write_transfer_plots(report, out="reports/")          # one PNG per (suite, task)
    print(format_markdown(report.rows))

    rows = build_aggregate_rows(report.groups, fraction=0.8)      # IQM, mean, optimality gap
    write_html_report(store, "out/")                              # one self-contained page

Modules: `curves` (read and align curves), `stats` (t intervals of means and ratios over seeds,
normalised AUC), `coverage` (how often those intervals cover the truth, simulated), `aggregate`
(rliable's IQM, optimality gap, stratified bootstrap; steps to X%), `aggregate_table` (its rows),
`style` (the paper's palette), `plots` (PNG), `tables` (rows and their csv/json/markdown forms),
`normalise` (scores / a fixed reference per task: the expert's return, or the best run), `milestones`
(the return at chosen env steps, window means, and the comparison with a reference method), `cost`
(wall time and throughput per run kind), `html` (the one-page report).
"""

import re
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Sequence

from tarp_core.errors import BadInput
from tarp_core.report.aggregate_table import (AggregateRow, aggregate_cells, build_aggregate_rows,
                                              format_aggregate_csv, format_aggregate_json,
                                              format_aggregate_markdown)
from tarp_core.report.curves import (EVAL_KEY, SPREAD_KEY, CurveGroup, align, collect_transfer_curves,
                                     describe_filters, parse_run_ids, run_label)
from tarp_core.report.milestones import WINDOW_PERCENT, add_study_columns, parse_steps
from tarp_core.report.normalise import average_over_tasks, reference_kind, references
from tarp_core.report.normalise import normalise as normalise_curves
from tarp_core.report.plots import CURVE_STATISTIC, plot_finetune, plot_transfer
from tarp_core.report.stats import mean_ci, normalised_auc, ratio_ci
from tarp_core.report.tables import (ReportRow, build_rows, describe_status_counts, format_csv,
                                     format_json, format_markdown, status_counts, table_cells)

DEFAULT_REPORT_DIR = Path("reports")
SUCCESS_KEY = "eval/success"  # logged by transfer runs on suites whose envs report info["success"]

__all__ = [
    "TransferReport", "transfer_report", "write_transfer_plots", "plot_path", "EVAL_KEY",
    "CurveGroup", "ReportRow", "align", "mean_ci", "ratio_ci", "normalised_auc", "collect_transfer_curves",
    "parse_run_ids", "run_label", "build_rows", "table_cells", "format_csv", "format_json",
    "format_markdown", "describe_status_counts", "AggregateRow", "build_aggregate_rows", "aggregate_cells",
    "format_aggregate_csv", "format_aggregate_json", "format_aggregate_markdown", "write_finetune_plots",
    "PLOT_KINDS", "parse_steps",
]
PLOT_KINDS = {"transfer": plot_transfer, "finetune": plot_finetune}
# Figures that compare a recipe's pretraining-data variants: transfer curves labelled "method [variant]".
VARIANT_PLOTS = ("num-tasks", "data-quality", "multi-source")
PLOT_KINDS.update({kind: plot_transfer for kind in VARIANT_PLOTS})


@dataclass
class TransferReport:
    groups: list
    rows: list
    statuses: Counter
    filters: dict = field(default_factory=dict)
    best: dict = field(default_factory=dict)  # "suite/task" -> the return a normalised report divides by
    references: dict = field(default_factory=dict)  # "suite/task" -> its normalise.Reference (what and why)

    @property
    def pairs(self) -> list:
        """The (suite, task) pairs that have something to plot, sorted."""
        return sorted({(r.suite, r.task) for r in self.rows if r.last_step is not None})

    @property
    def left_out(self) -> Counter:
        """Matching runs not in the numbers, by status ('no data' for runs without a curve)."""
        total = Counter()
        for r in self.rows:
            total.update(r.left_out)
        return total


def transfer_report(store, suite: Optional[str] = None, task: Optional[str] = None,
                    run_ids: Optional[Sequence[int]] = None, include_incomplete: bool = False,
                    metric: str = EVAL_KEY, normalise: bool = False, variants: Optional[dict] = None,
                    normalise_by: str = "expert", strict_reference: bool = False,
                    at_steps: Sequence[int] = (), reference: Optional[str] = None,
                    ratio_above: float = 0.0, **stats_kwargs) -> TransferReport:
    """Collect, group and summarise transfer runs' `metric` curves. BadInput when no run matches the
    filters, or when runs match but none of the included ones has a curve. `variants` (run id -> a
    recipe's data variant, see recipe_variants) splits a method's runs by the data they came from.

    With `normalise` each task's curves are divided by a reference return (normalise.py: by default
    the expert's evaluated return recorded in the store, falling back to the best reported run where
    there is none unless `strict_reference`; `normalise_by="best"` for the paper's Meta-World
    convention), and per-method rows averaged over the tasks are added.

    `at_steps` (env steps) and `reference` (a method label, e.g. "scratch") add the study columns of
    milestones.py to the rows: the value at each step, its ratio to the reference's, and the steps to
    reach the reference's final value. BadInput when no reported run has the reference's label.
    `ratio_above` sets the ratios' floor: (value - ratio_above) / (the reference's - ratio_above).
    """
    groups = collect_transfer_curves(store, suite=suite, task=task, run_ids=run_ids,
                                     include_incomplete=include_incomplete, key=metric, variants=variants)
    filters = describe_filters(suite, task, run_ids, include_incomplete)
    if not groups:
        raise BadInput(f"no transfer runs match {describe_filters(suite, task, run_ids)}")
    refs = {}
    if normalise:
        refs = references(groups, normalise_by, store, strict=strict_reference)
        groups = normalise_curves(groups, refs)
        groups = groups + average_over_tasks(groups)
    rows = build_rows(groups, **stats_kwargs)
    if at_steps or reference is not None:
        spreads = None  # one evaluation's spread, for returns as logged (a normalised curve has none)
        if at_steps and metric == EVAL_KEY and not normalise:
            spreads = store.metric_series([i for g in groups for i in g.run_ids], SPREAD_KEY)
        add_study_columns(rows, groups, at_steps, reference, spreads=spreads, ratio_above=ratio_above,
                          **stats_kwargs)
    statuses = status_counts(groups)
    if all(r.last_step is None for r in rows):
        hint = "" if include_incomplete else "; --include-incomplete includes unfinished runs"
        raise BadInput(f"no {metric} curves to report for {filters} "
                       f"(matching runs: {describe_status_counts(statuses)}){hint}")
    return TransferReport(groups, rows, statuses,
                          filters={"suite": suite, "task": task, "runs": list(run_ids) if run_ids else None,
                                   "include_incomplete": include_incomplete, "metric": metric,
                                   "normalised": bool(normalise),
                                   "normalised_by": reference_kind(refs.values()) if normalise else None,
                                   "at": list(at_steps), "reference": reference,
                                   "ratio_above": float(ratio_above) if reference is not None else None,
                                   "at_window_percent": WINDOW_PERCENT if at_steps else None},
                          best={f"{s}/{t}": r.value for (s, t), r in refs.items()},
                          references={f"{s}/{t}": r for (s, t), r in refs.items()})


RECIPE_TAG = "recipe"  # the tag `tarp experiment run` puts on every run a recipe made or reused


def recipe_runs(store, recipe: str, kind: Optional[str], run_ids: Optional[Sequence[int]] = None) -> list:
    """Ids of the `kind` runs (None: of every kind) tagged with `recipe` (and among `run_ids`, when
    given). BadInput when the recipe tagged no run at all."""
    tagged = store.tagged_runs(RECIPE_TAG, recipe)
    if not tagged:
        raise BadInput(f"no runs are tagged recipe={recipe} (tarp experiment run {recipe} tags the runs it makes)")
    wanted = set(run_ids) if run_ids else None
    return [r.id for r in store.list_runs(kind=kind, ids=tagged) if wanted is None or r.id in wanted]


def recipe_variants(store, recipe: str, run_ids: Sequence[int]) -> dict:
    """run id -> the data variant recipe `recipe` tagged it with (<recipe>/data), for the runs that have one."""
    out = {}
    for run_id in run_ids:
        values = store.run_tags(run_id).get(f"{recipe}/data")
        if values:
            out[run_id] = values[0]
    return out


def recipes_with_plot(plot: str) -> list:
    """The recipes whose figure is `plot` (e.g. data-quality: data-quality-dmc)."""
    from tarp_core.recipes import load_recipe, recipe_names

    return [name for name in recipe_names() if load_recipe(name).plot == plot]


def _slug(text) -> str:
    return re.sub(r"[^A-Za-z0-9_.+-]+", "_", str(text)) or "_"


def plot_path(out, suite: str, task: str, n_pairs: int = 1, kind: str = "transfer") -> Path:
    """Where the figure of (suite, task) goes: `out` names a .png file (only for a single pair) or a
    folder; by default reports/<kind>-<suite>-<task>.png."""
    name = f"{_slug(kind)}-{_slug(suite)}-{_slug(task)}.png"
    if out is None:
        return DEFAULT_REPORT_DIR / name
    out = Path(out)
    if out.suffix.lower() == ".png" and not out.is_dir():
        if n_pairs > 1:
            raise BadInput(f"--out {str(out)!r} names one file but the runs cover {n_pairs} (suite, task) "
                           "pairs; give a folder, or narrow with --suite/--task")
        return out
    return out / name


def default_ylabel(report: TransferReport) -> str:
    what = "success rate" if report.filters.get("metric") == SUCCESS_KEY else "return"
    if report.filters.get("normalised"):
        what += f" / {report.filters.get('normalised_by') or 'reference'} return on the task"
    return f"{what}\n{CURVE_STATISTIC}"


def write_plots(report: TransferReport, kind: str = "transfer", out=None, **plot_kwargs) -> list:
    """One PNG of `kind` (transfer, finetune) per (suite, task) of the report that has something to
    draw; returns the paths written."""
    draw = PLOT_KINDS[kind]
    pairs = report.pairs
    targets = [plot_path(out, s, t, len(pairs), kind) for s, t in pairs]  # validate before writing any
    plot_kwargs.setdefault("ylabel", default_ylabel(report))
    written = []
    for (suite, task), target in zip(pairs, targets):
        path = draw(report.groups, target, suite, task, **plot_kwargs)
        if path is not None:
            written.append(path)
    return written


def write_transfer_plots(report: TransferReport, out=None, **plot_kwargs) -> list:
    """One PNG per (suite, task) of the report; returns the paths written."""
    return write_plots(report, "transfer", out, **plot_kwargs)


def write_finetune_plots(report: TransferReport, out=None, **plot_kwargs) -> list:
    """Frozen vs finetuned, one PNG per (suite, task) that has finetuned runs. BadInput when none has."""
    if not any(g.finetune and g.curves for g in report.groups):
        raise BadInput(f"no finetuned transfer runs with data for {describe_filters(**_filter_args(report))} "
                       "(tarp transfer --finetune records them)")
    pairs = [p for p in report.pairs
             if any(g.finetune and g.curves and (g.suite, g.task) == p for g in report.groups)]
    if out is not None and Path(out).suffix.lower() == ".png" and len(pairs) > 1:
        raise BadInput(f"--out {str(out)!r} names one file but {len(pairs)} (suite, task) pairs have "
                       "finetuned runs; give a folder, or narrow with --suite/--task")
    sub = TransferReport([g for g in report.groups if (g.suite, g.task) in pairs],
                         [r for r in report.rows if (r.suite, r.task) in pairs], report.statuses,
                         report.filters, report.best, report.references)
    return write_plots(sub, "finetune", out, **plot_kwargs)


def _filter_args(report: TransferReport) -> dict:
    f = report.filters
    return {"suite": f.get("suite"), "task": f.get("task"), "run_ids": f.get("runs")}
