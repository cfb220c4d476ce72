"""Learning-curve plots as PNG files, drawn with matplotlib's Agg canvas (no display, no pyplot state).

Colours, dashes, markers and method order come from style.py (the paper's figure style): a hue per method
family, a lightness and dash per method, a marker per variant (finetuned, another downstream algorithm);
mean over seeds with a 95% Student-t band at each step (stats.mean_ci).
"""

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter

from tarp_core.report.curves import CurveGroup, align
from tarp_core.report.stats import mean_ci
from tarp_core.report.style import (BAND_ALPHA, DEFAULT_DPI, DEFAULT_SIZE_PX, LINE_WIDTH, assign_colours,
                                    assign_dashes, label_key, legend_order, split_label, steps_formatter,
                                    style_axes, variant_label, variant_marker)
MARKS_PER_CURVE = 8  # a variant's markers along its curve

CURVE_STATISTIC = "(mean over seeds, 95% t interval)"  # the y label's second line (one overflows the height)
DEFAULT_YLABEL = f"return\n{CURVE_STATISTIC}"


@dataclass
class PlotCurve:
    """What one line of the plot shows: mean over seeds and its band (NaN band for one seed)."""

    label: str
    steps: np.ndarray
    mean: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    seeds: int


def plot_curve(group: CurveGroup, confidence: float = 0.95) -> Optional[PlotCurve]:
    """The mean curve and t band of one group, or None if it has nothing to draw."""
    aligned = align(group.curves)
    if aligned.grid.size == 0:
        return None
    band = mean_ci(aligned.values, confidence)
    return PlotCurve(group.label, aligned.grid, band.mean, band.lo, band.hi, len(group.curves))


def _new_figure(size_px, dpi):
    fig = Figure(figsize=(size_px[0] / dpi, size_px[1] / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path, dpi) -> Path:
    """Written beside its final name and renamed, so a failed plot leaves no partial PNG."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".partial")
    fig.savefig(tmp, format="png", dpi=dpi)
    os.replace(tmp, path)
    return path


def draw_curves(ax, curves: Sequence[PlotCurve], colours: dict, legend_labels: Optional[dict] = None) -> None:
    """One line (and band) per curve on `ax`, in legend order."""
    by_label = {c.label: c for c in curves}
    dashes = assign_dashes(list(by_label))
    for label in legend_order(list(by_label)):
        c = by_label[label]
        colour = colours[label]
        seeds = f"{c.seeds} seed" + ("" if c.seeds == 1 else "s")
        name = (legend_labels or {}).get(label, label)
        marker = variant_marker(label) or ("o" if c.steps.size == 1 else None)
        ax.plot(c.steps, c.mean, linestyle=dashes[label], color=colour, linewidth=LINE_WIDTH,
                label=f"{name} ({seeds})", marker=marker, markersize=5,
                markevery=max(1, c.steps.size // MARKS_PER_CURVE))
        if c.seeds > 1 and np.all(np.isfinite(c.lo)):
            ax.fill_between(c.steps, c.lo, c.hi, color=colour, alpha=BAND_ALPHA, linewidth=0)
    ax.xaxis.set_major_formatter(FuncFormatter(steps_formatter))
    style_axes(ax)


def plot_learning_curves(curves: Sequence[PlotCurve], path, title: str,
                         size_px: tuple = DEFAULT_SIZE_PX, dpi: int = DEFAULT_DPI,
                         ylabel: str = DEFAULT_YLABEL) -> Path:
    """Write a PNG of exactly `size_px` pixels with one line (and band) per curve; returns its path."""
    if not curves:
        raise ValueError("nothing to plot")
    fig = _new_figure(size_px, dpi)
    ax = fig.add_subplot()
    draw_curves(ax, curves, assign_colours([c.label for c in curves]))
    ax.set_title(title)
    ax.set_xlabel("environment steps")
    ax.set_ylabel(ylabel)
    ax.legend(loc="best", frameon=False)
    fig.tight_layout()
    return _save(fig, path, dpi)


def plot_transfer(groups: Sequence[CurveGroup], path, suite: str, task: str, **kwargs) -> Optional[Path]:
    """The transfer figure of one (suite, task): every group with data becomes a curve.

    Returns None when no group has anything to draw.
    """
    curves = [c for c in (plot_curve(g) for g in groups if g.suite == suite and g.task == task) if c]
    if not curves:
        return None
    title = f"{suite} / {task}: transfer learning curves"
    return plot_learning_curves(curves, path, title, **kwargs)


def finetune_pairs(groups: Sequence[CurveGroup], suite: str, task: str) -> dict:
    """(method, algo) -> the curves of its frozen and finetuned variants on (suite, task), for every
    (method, algo) that has a finetuned variant with data."""
    curves = [c for c in (plot_curve(g) for g in groups if g.suite == suite and g.task == task) if c]
    pairs = {}
    for c in curves:
        method, algo, _ = split_label(c.label)
        pairs.setdefault((method, algo), []).append(c)
    return {k: v for k, v in pairs.items() if any(split_label(c.label)[2] for c in v)}


def plot_finetune(groups: Sequence[CurveGroup], path, suite: str, task: str, dpi: int = DEFAULT_DPI,
                  ylabel: str = DEFAULT_YLABEL) -> Optional[Path]:
    """Frozen vs finetuned encoders on one (suite, task): one panel per method that has finetuned runs,
    the finetuned curve marked with circles, both in the method's colour and dash, panels sharing their
    axes. None when no method on the pair has a finetuned run with data."""
    pairs = finetune_pairs(groups, suite, task)
    if not pairs:
        return None
    keys = sorted(pairs, key=lambda k: label_key(variant_label(*k)))
    cols = min(3, len(keys))
    rows = math.ceil(len(keys) / cols)
    fig = _new_figure((max(480, 400 * cols), 80 + 320 * rows), dpi)
    axes = fig.subplots(rows, cols, sharex=True, sharey=True, squeeze=False).ravel()
    colours = assign_colours([c.label for k in keys for c in pairs[k]])
    for ax, key in zip(axes, keys):
        legend = {c.label: ("finetuned" if split_label(c.label)[2] else "frozen") for c in pairs[key]}
        draw_curves(ax, pairs[key], colours, legend)
        ax.set_title(variant_label(*key))
        ax.legend(loc="best", frameon=False, fontsize="small")
    for ax in axes[len(keys):]:
        ax.set_visible(False)
    fig.supxlabel("environment steps")
    fig.supylabel(ylabel)
    fig.suptitle(f"{suite} / {task}: frozen vs finetuned encoder")
    fig.tight_layout()
    return _save(fig, path, dpi)
