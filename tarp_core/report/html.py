"""`tarp report --html DIR`: the whole study on one self-contained page, DIR/index.html.

Every figure is a PNG embedded as base64 and every table an HTML table; the page names no external
URL, so it opens from a file anywhere. Sections: transfer curves and tables per (suite, task), the
mean over tasks of suites with several tasks (normalised by each task's reference return: the
expert's, or the best run's where the store has none), the aggregate table (IQM, mean, optimality gap, steps to X%), frozen vs finetuned encoders, and, when the probe and
saliency report functions (tarp_core/report/analysis.py) are installed and the store holds probe runs,
their figures.
"""

import base64
import html
import importlib
import importlib.util
import os
import tempfile
from collections import Counter
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import List, Optional, Sequence

from tarp_core.errors import BadInput
from tarp_core.report.aggregate_table import DEFAULT_FRACTION, aggregate_cells, build_aggregate_rows
from tarp_core.report.curves import EVAL_KEY
from tarp_core.report.normalise import ALL_TASKS, references
from tarp_core.report.tables import numeric_columns, probe_cells, table_cells

ANALYSIS_MODULE = "tarp_core.report.analysis"
PROBE_KIND = "probe"
SALIENCY_TARGET = "saliency"

STYLE = """
body { font-family: -apple-system, 'Segoe UI', Helvetica, Arial, sans-serif; margin: 2em auto;
       max-width: 1100px; color: #222; background: #fff; padding: 0 1em; }
h1 { margin-bottom: 0.2em; } h2 { border-bottom: 1px solid #ccc; padding-bottom: 0.2em; margin-top: 2em; }
.meta { color: #555; } .note { color: #555; font-style: italic; }
table { border-collapse: collapse; margin: 0.8em 0; font-size: 0.9em; }
th, td { border: 1px solid #ddd; padding: 0.3em 0.6em; text-align: left; }
th { background: #f3f3f3; } td.num { text-align: right; font-variant-numeric: tabular-nums; }
figure { margin: 1em 0; } figure img { max-width: 100%; height: auto; border: 1px solid #eee; }
figcaption { color: #555; font-size: 0.9em; }
"""


@dataclass
class Section:
    """One part of the page: a heading, a short explanation, then figures and tables in order."""

    title: str
    text: str = ""
    items: list = field(default_factory=list)  # ("figure", path, caption) | ("table", titles, body, numeric)

    def figure(self, path, caption: str = "") -> None:
        self.items.append(("figure", Path(path), caption))

    def table(self, titles, body, numeric=()) -> None:
        self.items.append(("table", list(titles), [list(r) for r in body], set(numeric)))

    def note(self, text: str) -> None:
        self.items.append(("note", text))


def _esc(text) -> str:
    return html.escape(str(text), quote=True)


def png_data_uri(path) -> str:
    return "data:image/png;base64," + base64.b64encode(Path(path).read_bytes()).decode("ascii")


def html_table(titles: Sequence[str], body: Sequence[Sequence[str]], numeric=()) -> str:
    head = "".join(f"<th>{_esc(t)}</th>" for t in titles)
    rows = "".join("<tr>" + "".join(f'<td class="num">{_esc(c)}</td>' if i in numeric else f"<td>{_esc(c)}</td>"
                                    for i, c in enumerate(cells)) + "</tr>\n" for cells in body)
    return f"<table>\n<thead><tr>{head}</tr></thead>\n<tbody>\n{rows}</tbody>\n</table>\n"


def render_page(title: str, meta: Sequence[str], sections: Sequence[Section]) -> str:
    parts = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
             f"<title>{_esc(title)}</title><style>{STYLE}</style></head><body>",
             f"<h1>{_esc(title)}</h1>"]
    parts += [f'<p class="meta">{_esc(m)}</p>' for m in meta]
    if sections:
        parts.append("<ul>" + "".join(f'<li><a href="#s{i}">{_esc(s.title)}</a></li>'
                                      for i, s in enumerate(sections)) + "</ul>")
    for i, s in enumerate(sections):
        parts.append(f'<section id="s{i}"><h2>{_esc(s.title)}</h2>')
        if s.text:
            parts.append(f"<p>{_esc(s.text)}</p>")
        for item in s.items:
            if item[0] == "figure":
                _, path, caption = item
                parts.append(f'<figure><img alt="{_esc(caption or path.name)}" src="{png_data_uri(path)}">'
                             + (f"<figcaption>{_esc(caption)}</figcaption>" if caption else "") + "</figure>")
            elif item[0] == "table":
                parts.append(html_table(*item[1:]))
            else:
                parts.append(f'<p class="note">{_esc(item[1])}</p>')
        parts.append("</section>")
    parts.append("</body></html>\n")
    return "\n".join(parts)


# --- the sections -------------------------------------------------------------------------------

def _transfer_sections(store, tmp: Path, filters: dict, fraction: float, at_steps: Sequence[int] = (),
                       reference: Optional[str] = None) -> List[Section]:
    from tarp_core.report import transfer_report, write_finetune_plots, write_transfer_plots
    from tarp_core.report.milestones import add_study_columns, describe_at, describe_reference

    metric = filters.get("metric", EVAL_KEY)
    filters = {k: filters.get(k) for k in ("suite", "task", "run_ids", "include_incomplete", "metric", "variants")}
    try:
        report = transfer_report(store, **filters)
    except BadInput as err:
        return [Section("Transfer", f"No transfer results: {err}")]
    if at_steps or reference is not None:  # outside the try: a bad --reference is the user's error
        add_study_columns(report.rows, report.groups, at_steps, reference)
    sections = []
    plots = {(p.name): p for p in write_transfer_plots(report, out=tmp / "transfer")}
    what = "success rate" if metric.endswith("success") else "return"
    for suite, task in report.pairs:
        s = Section(f"Transfer: {suite} / {task}",
                    f"Evaluation {what} of a policy trained on {task} with each method's frozen representation "
                    "(finetuned and other downstream algorithms as their own lines): mean over seeds with a 95% "
                    "Student-t band; the table gives the value at the last step every seed reached and the area "
                    "under the curve divided by its step span.")
        png = plots.get(f"transfer-{_slug(suite)}-{_slug(task)}.png")
        if png:
            s.figure(png, f"{suite} / {task}: transfer learning curves")
        pair_rows = [r for r in report.rows if (r.suite, r.task) == (suite, task)]
        titles, body = table_cells(pair_rows, metric)
        s.table(titles, body, numeric_columns(titles))
        for line in (describe_at(pair_rows), describe_reference(pair_rows)):
            if line:
                s.note(line)
        sections.append(s)

    multi = sorted({g.suite for g in report.groups} - {None})
    multi = [su for su in multi if len({g.task for g in report.groups if g.suite == su}) > 1
             and metric == EVAL_KEY]  # a ratio to the best return; success rates need none
    for suite in multi:
        norm = transfer_report(store, **dict(filters, suite=suite), normalise=True, at_steps=at_steps,
                               reference=reference)
        s = Section(f"Mean over tasks: {suite}",
                    "Each task's curves divided by its reference return, then averaged over the tasks per seed "
                    "(seeds need a run on every task); mean over seeds with a 95% Student-t band. References: "
                    + "; ".join(r.describe() for _, r in sorted(norm.references.items())) + ".")
        for png in write_transfer_plots(norm, out=tmp / f"mean-{_slug(suite)}"):
            if _slug(ALL_TASKS) in png.name:
                s.figure(png, f"{suite}: normalised return, mean over tasks")
        titles, body = table_cells([r for r in norm.rows if r.task == ALL_TASKS], metric)
        s.table(titles, body, numeric_columns(titles))
        sections.append(s)

    normalise = not metric.endswith("success")
    refs = references(report.groups, "expert", store) if normalise else None
    rows = build_aggregate_rows(report.groups, fraction=fraction, normalise=normalise, refs=refs, reference=reference)
    if rows:
        described = "; ".join(r.describe() for _, r in sorted(refs.items())) if refs else ""
        s = Section("Aggregates over seeds and tasks",
                    "Per suite and method, over every seed and task, as rliable defines them: interquartile mean "
                    "and mean of the final scores " + (f"(each task divided by its reference return: {described})"
                                                       if normalise else "")
                    + ", optimality gap (mean shortfall from 1), with 95% stratified-bootstrap intervals (runs "
                    f"resampled within each task); and the first env step at which the method's mean curve reached "
                    f"{fraction * 100:g}% of the best method's final value (the suite's mean over tasks where it "
                    "has several)" + (f", and the first at which it reached {reference}'s final score" if reference
                                      else "") + ".")
        titles, body, numeric = aggregate_cells(rows)
        s.table(titles, body, numeric)
        sections.append(s)

    if any(g.finetune and g.curves for g in report.groups):
        s = Section("Frozen vs finetuned encoders",
                    "Per method with finetuned runs: the frozen encoder (plain line) against the encoder "
                    "finetuned with the downstream policy (circles); mean over seeds with a 95% Student-t band.")
        for png in write_finetune_plots(report, out=tmp / "finetune"):
            s.figure(png, png.stem.replace("finetune-", "").replace("-", " / ", 1))
        sections.append(s)
    return sections


def _analysis_sections(store, tmp: Path, filters: dict) -> List[Section]:
    """Probe and saliency figures, through analysis.py's functions, when both it and probe runs exist."""
    if importlib.util.find_spec(ANALYSIS_MODULE) is None:
        return []
    probes = store.list_runs(kind=PROBE_KIND, suite=filters.get("suite"), status="completed",
                             ids=filters.get("probe_ids"))
    if not probes:
        return []
    analysis = importlib.import_module(ANALYSIS_MODULE)
    sections = []
    if any(r.config.get("target") != SALIENCY_TARGET for r in probes):
        s = Section("Probing the frozen representations",
                    "A probe network trained on each encoder's frozen features over held-out episodes: the "
                    "normalised MSE of regressing the true state (1 = predicting the mean), and the accuracy of "
                    "classifying the background video against chance and the ceiling (the share of held-out "
                    "frames whose video training showed); mean over seeds with a 95% Student-t interval.")
        try:
            rows = analysis.probe_rows(store, run_ids=filters.get("probe_ids"), suite=filters.get("suite"))
            s.figure(analysis.plot_probe(rows, tmp / "probe.png"), "probe results per method")
            s.table(*probe_cells(rows))
        except Exception as err:  # another module's failure must not take the whole page down
            s.note(f"could not draw the probe results: {type(err).__name__}: {err}")
        sections.append(s)
    if any(r.config.get("target") == SALIENCY_TARGET for r in probes):
        s = Section("Saliency", "The mean absolute gradient of each representation with respect to the input "
                                "pixels, drawn over the same frames for every method (the latest saliency run "
                                "of each method).")
        try:
            ids = None  # by default the latest of each method, on the same frames
            if filters.get("probe_ids") is not None:
                ids = [r.id for r in probes if r.config.get("target") == SALIENCY_TARGET]
            s.figure(analysis.plot_saliency(store, ids, tmp / "saliency.png"), "saliency maps")
        except Exception as err:
            s.note(f"could not draw the saliency maps: {type(err).__name__}: {err}")
        sections.append(s)
    return sections


def _slug(text) -> str:
    from tarp_core.report import _slug as slug

    return slug(text)


def _run_summary(store) -> str:
    counts = Counter((r.kind, r.status) for r in store.list_runs())
    kinds = sorted({k for k, _ in counts})
    if not kinds:
        return "runs: none"
    return "runs: " + "; ".join(
        f"{k} " + ", ".join(f"{n} {s}" for (kk, s), n in sorted(counts.items()) if kk == k) for k in kinds)


def write_html_report(store, out_dir, suite: Optional[str] = None, task: Optional[str] = None,
                      run_ids: Optional[Sequence[int]] = None, include_incomplete: bool = False,
                      metric: str = EVAL_KEY, fraction: float = DEFAULT_FRACTION, recipe: Optional[str] = None,
                      title: Optional[str] = None, now: Optional[datetime] = None, at_steps: Sequence[int] = (),
                      reference: Optional[str] = None) -> Path:
    """Write out_dir/index.html; returns its path. `recipe` keeps the runs that recipe tagged; `at_steps`
    and `reference` add the study columns (milestones.py) to the transfer tables, and `reference` the
    steps to its final score to the aggregate table. BadInput when the selection has nothing to show,
    or no transfer run has the reference's label."""
    from tarp_core.report import recipe_runs, recipe_variants

    filters = {"suite": suite, "task": task, "run_ids": run_ids, "include_incomplete": include_incomplete,
               "metric": metric}
    title = title or ("tarp report" + (f": recipe {recipe}" if recipe else ""))
    transfer_section = []
    if recipe:
        filters["probe_ids"] = recipe_runs(store, recipe, PROBE_KIND, run_ids)
        filters["run_ids"] = recipe_runs(store, recipe, "transfer", run_ids)
        filters["variants"] = recipe_variants(store, recipe, filters["run_ids"])  # "tarp-bc [random]"
        if not filters["run_ids"]:  # an analysis-only recipe: no transfer section at all
            transfer_section = [Section("Transfer", f"Recipe {recipe} has no transfer runs.")]
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise BadInput(f"--html {str(out)!r} is a file; give a folder (the page is written as index.html in it)")
    with tempfile.TemporaryDirectory(prefix="tarp-report-") as tmp:
        tmp = Path(tmp)
        sections = ((transfer_section or _transfer_sections(store, tmp, filters, fraction, at_steps, reference))
                    + _analysis_sections(store, tmp, filters))
        if not any(item for s in sections for item in s.items):
            raise BadInput("nothing to report: " + " ".join(s.text for s in sections) if sections
                           else "nothing to report: the store has no transfer or probe runs")
        now = now or datetime.now(timezone.utc)
        chosen = ", ".join(f"{k}={v}" for k, v in (("recipe", recipe), ("suite", suite), ("task", task),
                                                     ("runs", ",".join(map(str, run_ids or [])) or None))
                           if v) or "all runs"
        meta = [f"store: {getattr(store, 'display_url', store.url)}",
                f"written: {now.strftime('%Y-%m-%d %H:%M UTC')}",
                f"selection: {chosen}" + ("" if include_incomplete else " (completed runs only)"),
                _run_summary(store)]
        page = render_page(title, meta, sections)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "index.html"
    partial = path.with_name(path.name + ".partial")
    partial.write_text(page, encoding="utf-8")
    os.replace(partial, path)
    return path
