"""`tarp report`: tables of transfer results (per task, or aggregated over seeds and tasks), learning-curve
PNGs (--plot transfer|finetune) and the one-page HTML report (--html DIR)."""

import json
import math
from typing import Optional

import typer

FORMATS = ("table", "csv", "json", "markdown")
PLOTS = ("transfer", "finetune", "probe", "saliency", "num-tasks", "data-quality", "multi-source")
TABLES = ("transfer", "aggregate", "cost", "protocols")
METRICS = {"return": "eval/return", "success": "eval/success"}

# One string per paragraph: typer keeps the line breaks of later docstring paragraphs.
HELP = "\n\n".join((
    "Compare transferred representations, one row per method and target task.",
    "Columns: the return at the last step and the area under the learning curve divided by its "
    "step span (so it reads as a mean return), each the mean over seeds with a 95% Student-t "
    "interval. Seeds evaluated at different steps are interpolated onto the union of "
    "their steps, within the span every seed covers. Completed runs only, unless "
    "--include-incomplete.",
    "--table aggregate: one row per suite and method over all its seeds and tasks, as rliable defines "
    "them: interquartile mean, mean and optimality gap of the final scores (each task divided by its "
    "reference return, see --normalise-by), with 95% stratified-bootstrap intervals (runs resampled within "
    "each task), and the env steps the mean curve took to reach --fraction of the best method's final value.",
    "--at STEPS adds the return at those env steps: each seed's mean of its evaluations within +-10% of "
    "the step (a seed with none there is missing at it); --reference METHOD compares every method with one "
    "(e.g. scratch): its return divided by the reference's at each --at step (a t interval on the "
    "log-ratio), and the env steps its mean curve needs to reach the reference's final return.",
    "--table cost: wall time and throughput of the selected runs, one row per run kind, method and size "
    "(the time a resumed run lay stopped is not counted).",
    "--table protocols (with --at): per frozen encoder run under both features protocols, the paired per-seed "
    "difference standardised minus raw of the window means at each step, mean with a 95% t interval.",
    "--html DIR writes DIR/index.html: every figure and table of the selected runs on one "
    "self-contained page.",
))


def register(app: typer.Typer) -> None:
    @app.command("report", help=HELP)
    def report(
        plot: Optional[str] = typer.Option(
            None, "--plot", metavar="KIND",
            help="Also draw a figure: 'transfer' writes one PNG per (suite, task), one curve per method, "
                 "mean over seeds with a 95% Student-t band; 'finetune' one PNG per (suite, task) with "
                 "finetuned runs, frozen vs finetuned encoder per method; 'probe' a bar chart of the probe "
                 "runs (tarp probe) with their table; 'saliency' the saliency maps of the latest saliency run "
                 "of each method (or of --runs) side by side on the same frames; 'num-tasks', 'data-quality', "
                 "'multi-source' the transfer curves of those recipes' runs (tarp experiment run), one per "
                 "method and pretraining-data variant, e.g. 'tarp-bc \\[random]'."),
        table: str = typer.Option(
            "transfer", "--table", metavar="TABLE",
            help="transfer: a row per method and task; aggregate: a row per method and suite over all "
                 "seeds and tasks (IQM, mean, optimality gap, steps to --fraction); cost: wall time of the "
                 "selected runs of every kind, a row per kind, method and size (median and total seconds, "
                 "processes, steps/s), to plan a study; there --task keeps pretraining and probe runs, which "
                 "serve every task."),
        at: Optional[str] = typer.Option(
            None, "--at", metavar="STEPS",
            help="For --table transfer: add each method's mean return at these env steps (comma list, e.g. "
                 "100000,200000 or 100k,200k), with its 95% Student-t interval over seeds and how many seeds "
                 "have a value there. A seed's value at STEP is the mean of its evaluations within +-10% of "
                 "STEP (at 100000: those at 90000-110000); a seed with no evaluation there is missing at it."),
        reference: Optional[str] = typer.Option(
            None, "--reference", metavar="METHOD",
            help="Compare every method with METHOD (a method of the table, e.g. scratch): the env steps its "
                 "mean curve needs to reach METHOD's final return ('not reached by N' if it does not within "
                 "the steps all its seeds cover) and, with --at, "
                 "its return / METHOD's at each step (ratio of means, 95% t interval on the log-ratio over "
                 "both's seeds; none when a mean is <= 0). With --table aggregate: the env steps to METHOD's "
                 "final normalised score."),
        ratio_above: Optional[float] = typer.Option(
            None, "--ratio-above", metavar="RETURN",
            help="For --table transfer with --at and --reference, where returns go below 0: the ratios are of "
                 "the gains above RETURN, (return - RETURN) / (METHOD's return - RETURN), e.g. a random "
                 "policy's return (tarp collect --policy random records it; docs/results.md has Doom "
                 "balanced's). Default 0: the ratio of the returns."),
        fraction: float = typer.Option(
            0.8, "--fraction", metavar="X",
            help="For --table aggregate: learning efficiency is the first env step at which a method's "
                 "mean curve reaches X times the best method's final value (0 < X <= 1)."),
        html_dir: Optional[str] = typer.Option(
            None, "--html", metavar="DIR",
            help="Write DIR/index.html, one self-contained page with every plot and table of the "
                 "selected runs (images embedded), instead of printing a table."),
        suite: Optional[str] = typer.Option(None, "--suite", help="Only runs of this suite (e.g. dmc)."),
        task: Optional[str] = typer.Option(None, "--task", help="Only runs on this target task (e.g. run)."),
        runs: Optional[str] = typer.Option(None, "--runs", metavar="IDS",
                                           help="Only these transfer run ids, comma-separated: 1,2,3 "
                                                "(run ids of any kind for --table cost)."),
        recipe: Optional[str] = typer.Option(
            None, "--recipe", metavar="NAME",
            help="Only the runs recipe NAME (or recipe file NAME.toml) made or reused (tarp experiment run "
                 "tags them)."),
        out: Optional[str] = typer.Option(
            None, "--out", metavar="PATH",
            help="Where the PNG goes: a .png file (one suite/task only) or a folder "
                 "(default: reports/KIND-SUITE-TASK.png; reports/probe.png, reports/saliency.png)."),
        fmt: str = typer.Option("table", "--format", metavar="FORMAT",
                                help="Output: table, csv, json or markdown (for docs/results.md)."),
        as_json: bool = typer.Option(False, "--json", help="Same as --format json."),
        include_incomplete: bool = typer.Option(
            False, "--include-incomplete",
            help="Also use running, failed and interrupted runs (default: completed runs only)."),
        metric: str = typer.Option("return", "--metric", metavar="METRIC",
                                   help="The curve to report: return (eval/return) or success "
                                        "(eval/success, the fraction of evaluation episodes that succeeded; "
                                        "metaworld and driving)."),
        normalise: Optional[bool] = typer.Option(
            None, "--normalise/--no-normalise",
            help="Divide each task's returns by a reference return (--normalise-by) and add rows averaged "
                 "over the tasks, as the paper reports Meta-World (default: on for --suite metaworld with "
                 "--metric return, off otherwise; --table aggregate: on for --metric return)."),
        normalise_by: Optional[str] = typer.Option(
            None, "--normalise-by", metavar="REF",
            help="expert: the expert's evaluated return on the task, as the store recorded it (tarp expert "
                 "eval, or a full-episode tarp collect --policy expert), fixed whatever runs are shown; a task "
                 "without one is an error. best: the best return any reported run reached on it (the paper's "
                 "convention; it moves with the runs shown). Default: expert, falling back to best (and "
                 "saying so) for tasks without an expert reference."),
    ):
        """Print the transfer or aggregate table; --plot writes PNGs, --html the one-page report."""
        from tarp_cli.context import get_store
        from tarp_core.errors import BadInput, unknown
        from tarp_core.report import (VARIANT_PLOTS, build_aggregate_rows, parse_run_ids, parse_steps,
                                      transfer_report, write_finetune_plots, write_plots)

        fmt = "json" if as_json else fmt.lower()
        if fmt not in FORMATS:
            raise unknown("format", fmt, FORMATS)
        if plot is not None and plot not in PLOTS:
            raise unknown("plot", plot, PLOTS)
        if table not in TABLES:
            raise unknown("table", table, TABLES)
        if out is not None and plot is None:
            raise BadInput("--out names where the figure goes; add --plot transfer")
        if not 0.0 < fraction <= 1.0:
            raise BadInput(f"--fraction must lie in (0, 1], got {fraction:g}")
        run_ids = parse_run_ids(runs)
        at_steps = parse_steps(at)
        if recipe is not None:
            from tarp_core.recipes.recipe import recipe_tag

            recipe = recipe_tag(recipe)  # the file a user ran names the same runs as its name
        if table == "cost":
            if plot is not None or html_dir is not None or at_steps or reference is not None:
                raise BadInput("--table cost takes no --plot, --html, --at or --reference")
            _print_cost(get_store(read_only=True), suite, task, run_ids, recipe, include_incomplete, fmt)
            return
        if table == "protocols" and not at_steps:
            raise BadInput("--table protocols compares the protocols at env steps: name them with --at, e.g. "
                           "--at 100000,200000")
        if at_steps and table not in ("transfer", "protocols"):
            raise BadInput("--at adds columns to --table transfer; leave it out of --table aggregate")
        if ratio_above is not None and not (table == "transfer" and at_steps and reference is not None
                                            and html_dir is None):
            raise BadInput("--ratio-above sets the floor of --table transfer's ratios to --reference at --at "
                           "steps: give it with both (and without --html)")
        if ratio_above is not None and not math.isfinite(ratio_above):
            raise BadInput(f"--ratio-above must be a finite return, got {ratio_above:g}")
        if (at_steps or reference is not None) and plot in ("probe", "saliency"):
            raise BadInput(f"--at and --reference compare transfer curves; --plot {plot} has none")
        if metric not in METRICS:
            raise unknown("metric", metric, sorted(METRICS))
        from tarp_core.report.normalise import NORMALISE_BY, references

        if normalise_by is not None and normalise_by not in NORMALISE_BY:
            raise unknown("--normalise-by", normalise_by, NORMALISE_BY)
        by, strict = normalise_by or "expert", normalise_by == "expert"

        if html_dir is not None:
            if plot is not None or out is not None:
                raise BadInput("--html writes every figure into the page; leave out --plot/--out")
            from tarp_core.report.html import write_html_report

            path = write_html_report(get_store(read_only=True), html_dir, suite=suite, task=task, run_ids=run_ids,
                                     include_incomplete=include_incomplete, metric=METRICS[metric],
                                     fraction=fraction, recipe=recipe, at_steps=at_steps, reference=reference)
            typer.echo(json.dumps({"html": str(path)}) if fmt == "json" else f"wrote {path}")
            return

        variants = None
        if recipe is not None or plot in VARIANT_PLOTS:
            from tarp_core.report import recipe_runs, recipe_variants, recipes_with_plot

            kind = "probe" if plot in ("probe", "saliency") else "transfer"
            # A data-variant figure without --recipe shows every recipe of that figure that has runs.
            names = [recipe] if recipe is not None else [
                n for n in recipes_with_plot(plot) if get_store(read_only=True).tagged_runs("recipe", n)]
            if not names:
                raise BadInput(f"no runs of a {plot} recipe in the store (tarp experiment run "
                               f"{' or '.join(recipes_with_plot(plot))} makes them)")
            chosen = {i for n in names for i in recipe_runs(get_store(read_only=True), n, kind, run_ids)}
            if not chosen:
                raise BadInput(f"recipe {' / '.join(names)} has no {kind} runs" + (" among --runs" if runs else ""))
            run_ids = sorted(chosen)
            variants = {}
            for n in names:
                variants.update(recipe_variants(get_store(read_only=True), n, run_ids))
        if plot in ("probe", "saliency"):
            if plot == "saliency" and recipe is not None:
                run_ids = [r.id for r in get_store(read_only=True).list_runs(ids=run_ids) if r.config.get("target") == "saliency"]
                if not run_ids:
                    raise BadInput(f"recipe {recipe} has no saliency runs")
            _analysis_plot(get_store(read_only=True), plot, out, suite, run_ids, fmt)
            return

        if table == "protocols":
            _print_protocols(get_store(read_only=True), suite, task, run_ids, include_incomplete, METRICS[metric], at_steps, fmt)
            return
        # The aggregate normalises by default (its optimality gap needs 1 = best); curves and the
        # transfer table only for Meta-World, unless told.
        curves_normalised = normalise if normalise is not None else suite == "metaworld" and metric == "return"
        scores_normalised = normalise if normalise is not None else metric == "return"
        result = transfer_report(get_store(read_only=True), suite=suite, task=task, run_ids=run_ids,
                                 include_incomplete=include_incomplete, metric=METRICS[metric],
                                 normalise=curves_normalised, variants=variants, normalise_by=by,
                                 strict_reference=strict, at_steps=at_steps,
                                 reference=reference if table == "transfer" else None,
                                 ratio_above=ratio_above or 0.0)
        if plot == "finetune":
            written = write_finetune_plots(result, out=out)
        else:
            written = write_plots(result, plot, out=out) if plot else []
        if table == "aggregate":
            if curves_normalised:  # the groups are divided by their references already
                refs = {(r.suite, r.task): r for r in result.references.values()}
            else:
                refs = references(result.groups, by, get_store(read_only=True), strict=strict) if scores_normalised else None
            rows = build_aggregate_rows(result.groups, fraction=fraction, normalise=scores_normalised,
                                        gap=scores_normalised or metric == "success", refs=refs,
                                        already_normalised=curves_normalised, reference=reference)
            _print_aggregate(result, rows, refs, written, fmt, include_incomplete)
            return
        _print(result, written, fmt, include_incomplete)


def _analysis_plot(store, plot: str, out, suite, run_ids, fmt: str) -> None:
    """--plot probe|saliency: analysis.py's figures of the probe runs (kind probe)."""
    from pathlib import Path

    from tarp_core.report import DEFAULT_REPORT_DIR
    from tarp_core.report.analysis import plot_probe, plot_saliency, probe_rows
    from tarp_core.report.tables import probe_cells, records_csv

    target = DEFAULT_REPORT_DIR if out is None else Path(out)
    if target.suffix.lower() != ".png":
        target = target / f"{plot}.png"
    if plot == "saliency":
        path = plot_saliency(store, run_ids, target)
        typer.echo(json.dumps({"plots": [str(path)]}) if fmt == "json" else f"wrote {path}")
        return
    rows = probe_rows(store, run_ids=run_ids, suite=suite)
    path = plot_probe(rows, target)
    records = [r.to_json() for r in rows]
    if fmt == "json":
        typer.echo(json.dumps({"rows": records, "plots": [str(path)]}, indent=2))
        return
    titles, body, numeric = probe_cells(rows)
    if fmt == "csv":
        _emit(records_csv(records, list(records[0])), [f"wrote {path}"], fmt)
    elif fmt == "markdown":
        from tarp_core.report.tables import markdown_table

        _emit(markdown_table(titles, body, numeric), [f"wrote {path}"], fmt)
    else:
        _print_table("probe results (held-out metric, mean over seeds)", titles, body, numeric)
        typer.echo(f"wrote {path}")


def _notes(result, written, include_incomplete: bool) -> list:
    from tarp_core.report import describe_status_counts

    notes = []
    left_out = result.left_out
    if left_out:
        hint = "" if include_incomplete else " (--include-incomplete to use unfinished runs)"
        notes.append(f"runs: {describe_status_counts(result.statuses)}; left out: "
                     + ", ".join(f"{n} {s}" for s, n in sorted(left_out.items())) + hint)
    if result.references:
        notes.append(_reference_note(result.references.values()))
    from tarp_core.report.milestones import describe_at, describe_reference

    notes += [line for line in (describe_at(result.rows), describe_reference(result.rows)) if line]
    notes += [f"wrote {path}" for path in written]
    return notes


def _emit(text_rows, notes, fmt: str) -> None:
    """csv/markdown to stdout with the notes on stderr (stdout stays machine-readable)."""
    typer.echo(text_rows, nl=False)
    for note in notes:
        typer.echo(note, err=True)


def _print(result, written, fmt: str, include_incomplete: bool) -> None:
    from tarp_core.report import format_csv, format_json, format_markdown

    notes = _notes(result, written, include_incomplete)
    if fmt == "json":
        typer.echo(format_json(result.rows, filters=result.filters, status_counts=dict(result.statuses),
                               plots=[str(p) for p in written]))
        return
    metric = result.filters.get("metric", "eval/return")
    if fmt in ("csv", "markdown"):
        _emit(format_csv(result.rows) if fmt == "csv" else format_markdown(result.rows, metric), notes, fmt)
        return
    from tarp_core.report import table_cells
    from tarp_core.report.tables import numeric_columns

    titles, body = table_cells(result.rows, metric)
    _print_table("transfer results", titles, body, numeric_columns(titles))
    for note in notes:
        typer.echo(note)


def _reference_note(refs) -> str:
    """One line: what each task's scores were divided by, its value and where it comes from."""
    return "normalised by: " + "; ".join(r.describe() for r in sorted(refs, key=lambda r: (r.suite, r.task)))


def _print_aggregate(result, rows, refs, written, fmt: str, include_incomplete: bool) -> None:
    from tarp_core.report import (aggregate_cells, format_aggregate_csv, format_aggregate_json,
                                  format_aggregate_markdown)

    notes = _notes(result, written, include_incomplete)
    normalised = bool(rows and rows[0].normalised)
    if normalised and refs and not result.references:
        notes.insert(0, _reference_note(refs.values()))
    if fmt == "json":
        typer.echo(format_aggregate_json(rows, table="aggregate", filters=result.filters,
                                         status_counts=dict(result.statuses), plots=[str(p) for p in written],
                                         references={f"{s}/{t}": r.to_json() for (s, t), r in sorted(refs.items())}
                                         if normalised and refs else {}))
        return
    if fmt in ("csv", "markdown"):
        _emit((format_aggregate_csv if fmt == "csv" else format_aggregate_markdown)(rows), notes, fmt)
        return
    title = "aggregate over seeds and tasks" + (f" (scores / {rows[0].reference} return on the task)"
                                                 if normalised else "")
    _print_table(title, *aggregate_cells(rows))
    for note in notes:
        typer.echo(note)


def _print_cost(store, suite, task, run_ids, recipe, include_incomplete: bool, fmt: str) -> None:
    """--table cost: wall time per (kind, method, size) of the selected runs (report/cost.py)."""
    from tarp_core.errors import BadInput
    from tarp_core.report import recipe_runs
    from tarp_core.report.cost import (cost_cells, cost_rows, format_cost_csv, format_cost_json,
                                       format_cost_markdown)

    if recipe is not None:
        run_ids = recipe_runs(store, recipe, None, run_ids)  # every kind
        if not run_ids:
            raise BadInput(f"recipe {recipe} has no runs among --runs")
    rows = cost_rows(store, suite=suite, task=task, run_ids=run_ids, include_incomplete=include_incomplete)
    left = sum(n for r in rows for n in r.left_out.values())
    notes = [f"left out: {left} runs without an end time or not completed (see 'runs left out')"
             + ("" if include_incomplete else "; --include-incomplete times failed and interrupted runs too")] \
        if left else []
    if fmt == "json":
        typer.echo(format_cost_json(rows, table="cost", filters={"suite": suite, "task": task, "runs": run_ids,
                                                               "recipe": recipe,
                                                               "include_incomplete": include_incomplete}))
        return
    if fmt in ("csv", "markdown"):
        _emit(format_cost_csv(rows) if fmt == "csv" else format_cost_markdown(rows), notes, fmt)
        return
    _print_table("wall time per run kind (end - start of each run, less any time it lay stopped before a resume; a process may train several seeds)",
                 *cost_cells(rows))
    for note in notes:
        typer.echo(note)


def _print_protocols(store, suite, task, run_ids, include_incomplete, metric, steps, fmt) -> None:
    """--table protocols: standardised minus raw, paired by seed (report/protocols.py)."""
    from tarp_core.errors import BadInput
    from tarp_core.report.curves import collect_transfer_curves
    from tarp_core.report.protocols import protocol_cells, protocol_records, protocol_rows
    from tarp_core.report.tables import markdown_table, records_csv

    groups = collect_transfer_curves(store, suite=suite, task=task, run_ids=run_ids,
                                     include_incomplete=include_incomplete, key=metric)
    rows = protocol_rows(groups, steps)
    if not rows:
        raise BadInput("no frozen encoder among the selected runs has runs under both features protocols "
                       "(standardised and raw)")
    titles, body = protocol_cells(rows)
    if fmt == "json":
        typer.echo(json.dumps(protocol_records(rows), indent=2))
    elif fmt == "markdown":
        typer.echo(markdown_table(titles, body, numeric=set(range(3, len(titles)))))
    elif fmt == "csv":
        typer.echo(records_csv([dict(zip(titles, cells)) for cells in body], titles), nl=False)
    else:
        _print_table("standardised minus raw features, paired by seed (window means of +-10% around each step)",
                     titles, body, set(range(3, len(titles))))


def _print_table(title: str, titles, body, numeric) -> None:
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    table = Table(title=title, title_justify="left")
    for i, name in enumerate(titles):
        table.add_column(name, justify="right" if i in numeric else "left")
    for cells in body:
        table.add_row(*(escape(str(c)) for c in cells))  # labels hold brackets: "tarp-bc [random]"
    Console(width=max(Console().width, 140)).print(table)
