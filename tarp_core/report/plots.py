"""Learning-curve plots as PNG files, drawn with matplotlib's Agg canvas (no display, no pyplot state).

Colours follow the paper's figures: task-induced methods (tarp-*) in shades of blue, unsupervised
ones (atc, vae, pred-*) in greens and browns, baselines (scratch, oracle, policy-transfer) in grey
and purple. A finetuned variant keeps its method's colour and is drawn dashed.
"""

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter

from tarp_core.report.curves import (BASELINE, FAMILY_ORDER, FINETUNE_SUFFIX, OTHER, TASK_INDUCED,
                                     UNSUPERVISED, CurveGroup, align, base_method, legend_order,
                                     method_family)
from tarp_core.report.stats import DEFAULT_RESAMPLES, DEFAULT_RNG_SEED, bootstrap_ci

# Fixed colours for the methods we know, so a method looks the same in every figure.
KNOWN_COLOURS = {
    "tarp-bc": "#0F52BA",      # the paper's sapphire
    "tarp-v": "#5DA5E8",
    "tarp-cql": "#17307A",
    "tarp-bisim": "#7FB8F0",
    "tarp-v+bc": "#2E6FD0",
    "atc": "#2E8B57",
    "vae": "#8B5A2B",
    "pred-o": "#6B8E23",
    "pred-r+o": "#A0522D",
    "scratch": "#7F7F7F",
    "oracle": "#6A3D9A",
    "policy-transfer": "#B39DDB",
}
# Further colours per family, handed out in order to methods without a fixed colour.
SPARE_COLOURS = {
    TASK_INDUCED: ("#004C99", "#4169E1", "#89CFF0", "#1F3A93"),
    UNSUPERVISED: ("#556B2F", "#C19A6B", "#228B22", "#704214"),
    BASELINE: ("#404040", "#9E67AB", "#B0B0B0"),
    OTHER: ("#D62728", "#FF7F0E", "#E377C2", "#BCBD22", "#17BECF"),
}
DEFAULT_SIZE_PX = (960, 600)
DEFAULT_DPI = 120


def assign_colours(labels: Sequence[str]) -> dict:
    """label -> colour; variants of one method share its colour, unknown methods take spares in order."""
    colours, spare_used = {}, {f: 0 for f in FAMILY_ORDER}
    for method in sorted({base_method(l) for l in labels}):
        if method in KNOWN_COLOURS:
            colours[method] = KNOWN_COLOURS[method]
        else:
            family = method_family(method)
            spares = SPARE_COLOURS[family]
            colours[method] = spares[spare_used[family] % len(spares)]
            spare_used[family] += 1
    return {label: colours[base_method(label)] for label in labels}


@dataclass
class PlotCurve:
    """What one line of the plot shows: mean over seeds and its band (NaN band for one seed)."""

    label: str
    steps: np.ndarray
    mean: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    seeds: int


def plot_curve(group: CurveGroup, confidence: float = 0.95, n_resamples: int = DEFAULT_RESAMPLES,
               seed: int = DEFAULT_RNG_SEED) -> Optional[PlotCurve]:
    """The mean curve and bootstrap band of one group, or None if it has nothing to draw."""
    aligned = align(group.curves)
    if aligned.grid.size == 0:
        return None
    band = bootstrap_ci(aligned.values, confidence, n_resamples, seed)
    return PlotCurve(group.label, aligned.grid, band.mean, band.lo, band.hi, len(group.curves))


def _steps_formatter(x, _pos):
    if abs(x) >= 1e6:
        return f"{x / 1e6:g}M"
    if abs(x) >= 1e3:
        return f"{x / 1e3:g}k"
    return f"{x:g}"


def plot_learning_curves(curves: Sequence[PlotCurve], path, title: str,
                         size_px: tuple = DEFAULT_SIZE_PX, dpi: int = DEFAULT_DPI,
                         ylabel: str = "return (mean over seeds, 95% bootstrap CI)") -> Path:
    """Write a PNG of exactly `size_px` pixels with one line (and band) per curve; returns its path.

    The file is written beside its final name and renamed, so a failed plot leaves no partial PNG.
    """
    if not curves:
        raise ValueError("nothing to plot")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig = Figure(figsize=(size_px[0] / dpi, size_px[1] / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    by_label = {c.label: c for c in curves}
    colours = assign_colours(list(by_label))
    for label in legend_order(list(by_label)):
        c = by_label[label]
        colour = colours[label]
        style = "--" if label.endswith(FINETUNE_SUFFIX) else "-"
        seeds = f"{c.seeds} seed" + ("" if c.seeds == 1 else "s")
        ax.plot(c.steps, c.mean, style, color=colour, linewidth=2.0, label=f"{label} ({seeds})",
                marker="o" if c.steps.size == 1 else None)
        if c.seeds > 1 and np.all(np.isfinite(c.lo)):
            ax.fill_between(c.steps, c.lo, c.hi, color=colour, alpha=0.2, linewidth=0)
    ax.set_title(title)
    ax.set_xlabel("environment steps")
    ax.set_ylabel(ylabel)
    ax.xaxis.set_major_formatter(FuncFormatter(_steps_formatter))
    ax.grid(True, alpha=0.3)
    ax.spines[["top", "right"]].set_visible(False)
    ax.legend(loc="best", frameon=False)
    fig.tight_layout()
    tmp = path.with_name(path.name + ".partial")
    fig.savefig(tmp, format="png", dpi=dpi)
    os.replace(tmp, path)
    return path


def plot_transfer(groups: Sequence[CurveGroup], path, suite: str, task: str, **kwargs) -> Optional[Path]:
    """The transfer figure of one (suite, task): every group with data becomes a curve.

    Returns None when no group has anything to draw.
    """
    curves = [c for c in (plot_curve(g) for g in groups if g.suite == suite and g.task == task) if c]
    if not curves:
        return None
    title = f"{suite} / {task}: transfer learning curves"
    return plot_learning_curves(curves, path, title, **kwargs)
