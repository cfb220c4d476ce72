"""What standardising a frozen encoder's features changes, seed by seed: `tarp report --table protocols`.

For every method whose frozen runs hold both features protocols on a (suite, task) (the groups "atc" and
"atc (raw)", tarp_core.report.curves), each seed run under both is paired, and at each `--at` step the
difference standardised minus raw of its window means (milestones.window_mean) is taken; the row gives
the mean difference over the paired seeds with a 95% Student-t interval (a paired t interval: the seed
fixes the env's and the agent's random draws, so the pairing removes that share of the spread). A seed
run under one protocol only is left out of the pairs.
"""

from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence

import numpy as np

from tarp_core.report.curves import CurveGroup
from tarp_core.report.milestones import window_mean
from tarp_core.report.stats import mean_ci
from tarp_core.report.style import RAW, split_label


@dataclass
class PairedAt:
    step: int
    pairs: int
    mean: Optional[float] = None
    ci_lo: Optional[float] = None
    ci_hi: Optional[float] = None


@dataclass
class ProtocolRow:
    suite: str
    task: str
    method: str
    seeds: List[int] = field(default_factory=list)  # the seeds run under both protocols
    at: List[PairedAt] = field(default_factory=list)


def protocol_rows(groups: Sequence[CurveGroup], steps: Sequence[int], confidence: float = 0.95) -> List[ProtocolRow]:
    """One row per (suite, task, method) with runs under both protocols (see the module docstring)."""
    by_label: Dict[tuple, CurveGroup] = {(g.suite, g.task, g.label): g for g in groups}
    rows = []
    for (suite, task, label), raw in sorted(by_label.items(), key=lambda kv: tuple(str(x) for x in kv[0])):
        method, algo, finetune = split_label(label)
        if not label.endswith(f"({RAW})") or finetune or algo:
            continue
        standardised = by_label.get((suite, task, method))
        if standardised is None:
            continue
        std_seeds = {c.seed: c for c in standardised.curves}
        raw_seeds = {c.seed: c for c in raw.curves}
        seeds = sorted(s for s in std_seeds if s in raw_seeds and s is not None)
        row = ProtocolRow(suite, task, method, seeds)
        for step in steps:
            diffs = []
            for seed in seeds:
                a, b = window_mean(std_seeds[seed], step), window_mean(raw_seeds[seed], step)
                if a is not None and b is not None:
                    diffs.append(a - b)
            at = PairedAt(int(step), len(diffs))
            if diffs:
                at.mean, at.ci_lo, at.ci_hi = (float(x) if np.isfinite(x) else None
                                               for x in mean_ci(np.array(diffs), confidence))
            row.at.append(at)
        rows.append(row)
    return rows


def protocol_cells(rows: Sequence[ProtocolRow]) -> tuple:
    """(titles, body) of the table."""
    from tarp_core.report.tables import fmt_ci

    steps = [a.step for a in rows[0].at] if rows else []
    titles = ["suite", "task", "method", "paired seeds"] + [f"standardised - raw @ {s:,} (95% CI)" for s in steps]
    body = [[r.suite or "-", r.task or "-", r.method, str(len(r.seeds))]
            + [fmt_ci(a.mean, a.ci_lo, a.ci_hi) if a.mean is not None else "-" for a in r.at] for r in rows]
    return titles, body


def protocol_records(rows: Sequence[ProtocolRow]) -> list:
    return [{"suite": r.suite, "task": r.task, "method": r.method, "seeds": r.seeds,
             "at": [vars(a) for a in r.at]} for r in rows]
