"""`tarp report`: tables of transfer results and, with --plot transfer, learning-curve PNGs."""

from typing import Optional

import typer

FORMATS = ("table", "csv", "json", "markdown")
PLOTS = ("transfer",)
METRICS = {"return": "eval/return", "success": "eval/success"}

# One string per paragraph: typer keeps the line breaks of later docstring paragraphs.
HELP = "\n\n".join((
    "Compare transferred representations, one row per method and target task.",
    "Columns: the return at the last step and the area under the learning curve divided by its "
    "step span (so it reads as a mean return), each the mean over seeds with a 95% percentile "
    "bootstrap interval. Seeds evaluated at different steps are interpolated onto the union of "
    "their steps, within the span every seed covers. Completed runs only, unless "
    "--include-incomplete.",
))


def register(app: typer.Typer) -> None:
    @app.command("report", help=HELP)
    def report(
        plot: Optional[str] = typer.Option(
            None, "--plot", metavar="KIND",
            help="Also draw a figure: 'transfer' writes one PNG per (suite, task), one curve per method, "
                 "mean over seeds with a 95% bootstrap band."),
        suite: Optional[str] = typer.Option(None, "--suite", help="Only runs of this suite (e.g. dmc)."),
        task: Optional[str] = typer.Option(None, "--task", help="Only runs on this target task (e.g. run)."),
        runs: Optional[str] = typer.Option(None, "--runs", metavar="IDS",
                                           help="Only these transfer run ids, comma-separated: 1,2,3."),
        out: Optional[str] = typer.Option(
            None, "--out", metavar="PATH",
            help="Where the PNG goes: a .png file (one suite/task only) or a folder "
                 "(default: reports/transfer-SUITE-TASK.png)."),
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
            help="Divide each task's returns by the best return any reported run reached on it and add "
                 "rows averaged over the tasks, as the paper reports Meta-World (default: on for "
                 "--suite metaworld with --metric return, off otherwise)."),
    ):
        """Print the transfer table; with --plot transfer also write one PNG per (suite, task)."""
        from tarp_cli.context import get_store
        from tarp_core.errors import BadInput, unknown
        from tarp_core.report import parse_run_ids, transfer_report, write_transfer_plots

        fmt = "json" if as_json else fmt.lower()
        if fmt not in FORMATS:
            raise unknown("format", fmt, FORMATS)
        if plot is not None and plot not in PLOTS:
            raise unknown("plot", plot, PLOTS)
        if out is not None and plot is None:
            raise BadInput("--out names where the figure goes; add --plot transfer")
        run_ids = parse_run_ids(runs)

        if metric not in METRICS:
            raise unknown("metric", metric, sorted(METRICS))
        if normalise is None:
            normalise = suite == "metaworld" and metric == "return"
        result = transfer_report(get_store(), suite=suite, task=task, run_ids=run_ids,
                                 include_incomplete=include_incomplete, metric=METRICS[metric],
                                 normalise=normalise)
        written = write_transfer_plots(result, out=out) if plot == "transfer" else []
        _print(result, written, fmt, include_incomplete)


def _print(result, written, fmt: str, include_incomplete: bool) -> None:
    from tarp_core.report import describe_status_counts, format_csv, format_json, format_markdown

    notes = []
    left_out = result.left_out
    if left_out:
        hint = "" if include_incomplete else " (--include-incomplete to use unfinished runs)"
        notes.append(f"runs: {describe_status_counts(result.statuses)}; left out: "
                     + ", ".join(f"{n} {s}" for s, n in sorted(left_out.items())) + hint)
    if result.best:
        notes.append("normalised by the best return on each task: "
                     + ", ".join(f"{k} {v:.1f}" for k, v in sorted(result.best.items())))
    notes += [f"wrote {path}" for path in written]

    if fmt == "json":
        typer.echo(format_json(result.rows, filters=result.filters, status_counts=dict(result.statuses),
                               plots=[str(p) for p in written]))
        return
    if fmt in ("csv", "markdown"):
        typer.echo((format_csv if fmt == "csv" else format_markdown)(result.rows), nl=False)
        for note in notes:  # keep stdout machine-readable
            typer.echo(note, err=True)
        return
    _print_table(result.rows)
    for note in notes:
        typer.echo(note)


def _print_table(rows) -> None:
    from rich.console import Console
    from rich.table import Table

    from tarp_core.report import table_cells

    titles, body = table_cells(rows)
    table = Table(title="transfer results", title_justify="left")
    for i, title in enumerate(titles):
        table.add_column(title, justify="right" if 3 <= i <= 6 else "left")
    for cells in body:
        table.add_row(*cells)
    Console(width=max(Console().width, 140)).print(table)
