"""The walker study's answer read back from its store (docs/studies/walker-study.db, issue 15): the
transfer table at 100k and 200k env steps with each method's ratio to scratch, the probe table and
the learning-curve figure, as `tarp demo` ends by showing them. Every number comes from the same
functions as `tarp report`, so `STUDY_COMMAND` prints the same table.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import List, Optional

from tarp_core.errors import BadInput

STUDY_RECIPE = "walker-study"
SUITE, TASK = "dmc", "run"
AT_STEPS = (100_000, 200_000)
REFERENCE = "scratch"
STUDY_FILE = Path("docs") / "studies" / f"{STUDY_RECIPE}.db"
STUDY_COMMAND = (f"tarp --db sqlite:///{STUDY_FILE} report --recipe {STUDY_RECIPE} --task {TASK} "
                 f"--at {','.join(str(s) for s in AT_STEPS)} --reference {REFERENCE} --format markdown")
PROBE_COMMAND = f"tarp --db sqlite:///{STUDY_FILE} report --recipe {STUDY_RECIPE} --plot probe --format markdown"


def repository_study_store() -> Optional[Path]:
    """The study store of the tarp checkout this package runs from, if it has one (a wheel has none)."""
    path = Path(__file__).resolve().parents[2] / STUDY_FILE
    return path if path.is_file() else None


@dataclass
class StudySummary:
    runs: int                       # runs the study's recipe has made so far (every kind)
    completed: int
    transfer_table: Optional[str]   # markdown, or None before the first transfer completes
    probe_table: Optional[str]
    plots: List[Path] = field(default_factory=list)

    def to_json(self) -> dict:
        return {"runs": self.runs, "completed": self.completed, "plots": [str(p) for p in self.plots],
                "has_transfers": self.transfer_table is not None, "has_probes": self.probe_table is not None}


def study_summary(store, out_dir) -> StudySummary:
    """What the study's store holds so far: its completed transfers' table (with the ratio to scratch
    once scratch has runs) and figure under `out_dir`, and its probe table."""
    from tarp_core.report import recipe_runs, transfer_report, write_transfer_plots
    from tarp_core.report.analysis import probe_rows
    from tarp_core.report.tables import format_markdown, markdown_table, probe_cells

    every = store.list_runs(ids=recipe_runs(store, STUDY_RECIPE, None))
    transfers = [r.id for r in every if r.kind == "transfer"]
    table, plots = None, []
    if transfers:
        report = None
        for reference in (REFERENCE, None):  # no ratio column until scratch has a completed run
            try:
                report = transfer_report(store, suite=SUITE, task=TASK, run_ids=transfers, at_steps=AT_STEPS,
                                         reference=reference)
                break
            except BadInput:
                continue
        if report is not None:
            table = format_markdown(report.rows)
            plots = write_transfer_plots(report, out=Path(out_dir))
    probes = [r.id for r in every if r.kind == "probe"]
    probe_table = None
    if probes:
        try:
            titles, body, numeric = probe_cells(probe_rows(store, run_ids=probes))
            probe_table = markdown_table(titles, body, numeric)
        except BadInput:  # no probe has completed yet
            pass
    return StudySummary(len(every), sum(r.status == "completed" for r in every), table, probe_table, plots)
