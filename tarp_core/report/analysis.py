"""Reports of the analysis runs (kind "probe"): probe results per method (paper figure 7a-b) and
saliency maps side by side on the same frames (figure 6).

    rows = probe_rows(store, suite="dmc")          # one row per (suite, method, target)
    plot_probe(rows, "reports/probe.png")
    plot_saliency(store, None, "reports/saliency.png")   # latest saliency run of each method
"""

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import numpy as np

from tarp_core.errors import BadInput
from tarp_core.report.style import assign_colours, legend_order
from tarp_core.report.stats import mean_ci

PROBE_KIND = "probe"
COMPLETED = "completed"
# The held-out metric each probe target is reported by, the panel's title and its y label.
PROBE_METRICS = {
    "state": ("probe/state_mse", "state prediction", "held-out MSE, normalised per dimension"),
    "background": ("probe/background_accuracy", "background classification", "held-out accuracy"),
}
CHANCE_KEY = "probe/background_chance"
# The share of held-out frames whose video some training episode showed: the most a probe can get right.
SEEN_KEY = "probe/background_seen"
SALIENCY_TARGET = "saliency"
MAPS_KIND = "saliency-maps"
MAX_SALIENCY_FRAMES = 6


@dataclass
class ProbeRow:
    """The probes of one method on one target: mean over runs (seeds) and its 95% Student-t interval."""

    suite: Optional[str]
    method: str
    target: str
    metric: str
    mean: float
    lo: float              # NaN with a single run
    hi: float
    seeds: int
    run_ids: List[int] = field(default_factory=list)
    values: List[float] = field(default_factory=list)
    chance: Optional[float] = None   # background: mean chance level of the runs' held-out splits
    ceiling: Optional[float] = None  # background: mean share of held-out frames with a video seen in training

    def to_json(self) -> Dict:
        out = asdict(self)
        for key in ("lo", "hi"):
            out[key] = None if not np.isfinite(out[key]) else out[key]
        return out


def _describe(suite, run_ids) -> str:
    parts = [f"kind={PROBE_KIND}", "target=state|background", f"status={COMPLETED}"]
    if suite:
        parts.append(f"suite={suite}")
    if run_ids:
        parts.append("runs=" + ",".join(str(i) for i in run_ids))
    return " ".join(parts)


def probe_rows(store, run_ids: Optional[Sequence[int]] = None, suite: Optional[str] = None) -> List[ProbeRow]:
    """Rows of the completed state and background probes, grouped by (suite, method, target).

    Each run counts once (its final held-out metric); a group's CI is over its runs. Rows are in the
    figures' order (task-induced, unsupervised, baselines). BadInput when nothing matches.
    """
    runs = store.list_runs(kind=PROBE_KIND, suite=suite, ids=run_ids, status=COMPLETED)
    groups: Dict[tuple, list] = {}
    for run in runs:
        target = run.config.get("target")
        if target not in PROBE_METRICS:
            continue  # saliency runs share the kind
        last = store.last_metrics(run.id)
        key = PROBE_METRICS[target][0]
        if key not in last:
            continue
        chance, seen = (last[k].value if k in last else None for k in (CHANCE_KEY, SEEN_KEY))
        groups.setdefault((run.suite, run.method or "pretrained", target), []).append(
            (run.id, last[key].value, chance, seen))
    if not groups:
        raise BadInput(f"no probe results match {_describe(suite, run_ids)}; run `tarp probe` first")
    rows = []
    for (row_suite, method, target), found in groups.items():
        ids, values, chances, seen = zip(*found)
        band = mean_ci(np.array(values))
        rows.append(ProbeRow(row_suite, method, target, PROBE_METRICS[target][0], float(band.mean),
                             float(band.lo), float(band.hi), len(found), list(ids), list(values),
                             _mean_of_known(chances), _mean_of_known(seen)))
    order = {m: i for i, m in enumerate(legend_order(sorted({r.method for r in rows})))}
    return sorted(rows, key=lambda r: (r.suite or "", list(PROBE_METRICS).index(r.target), order[r.method]))


def _mean_of_known(values) -> Optional[float]:
    """The mean of the values that are not None; None when none is known."""
    known = [v for v in values if v is not None]
    return float(np.mean(known)) if known else None


def _save(fig, path) -> Path:
    from tarp_core.analysis.saliency import save_png  # the one atomic PNG writer of the analyses

    return save_png(fig, Path(path))


def plot_probe(rows: Sequence[ProbeRow], out_path) -> Path:
    """One bar chart per (suite, target): a bar per method (mean over seeds, 95% CI whiskers, each
    run a dot); the background panel draws the chance level as a dashed line and the ceiling (the share of
    held-out frames whose video was seen in training) as a dotted one. Returns the PNG path."""
    from matplotlib.figure import Figure

    if not rows:
        raise ValueError("no probe rows to plot")
    panels = sorted({(r.suite or "", r.target) for r in rows}, key=lambda p: (p[0], list(PROBE_METRICS).index(p[1])))
    colours = assign_colours(sorted({r.method for r in rows}))
    bars = max(sum((r.suite or "", r.target) == p for r in rows) for p in panels)
    fig = Figure(figsize=(max(4.8, 0.5 * bars + 1.2) * len(panels), 4.4), dpi=110)
    for p, (suite, target) in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), p + 1)
        panel = [r for r in rows if (r.suite or "", r.target) == (suite, target)]
        x = np.arange(len(panel))
        ax.bar(x, [r.mean for r in panel], color=[colours[r.method] for r in panel], width=0.7)
        for i, r in enumerate(panel):
            if np.isfinite(r.lo) and np.isfinite(r.hi):
                ax.errorbar(i, r.mean, yerr=[[r.mean - r.lo], [r.hi - r.mean]], color="black", capsize=4,
                            linewidth=1.2)
            ax.scatter(np.full(len(r.values), i), r.values, color="black", s=10, zorder=3, alpha=0.6)
        chances = [r.chance for r in panel if r.chance is not None]
        ceilings = [r.ceiling for r in panel if r.ceiling is not None]
        if target == "background" and chances:
            ax.axhline(float(np.mean(chances)), color="black", linestyle="--", linewidth=1.2, label="chance")
        if target == "background" and ceilings:
            ax.axhline(float(np.mean(ceilings)), color="black", linestyle=":", linewidth=1.2,
                       label="ceiling (video seen in training)")
        if target == "background" and (chances or ceilings):
            ax.legend(loc="lower right", frameon=True, framealpha=0.9, fontsize=8)
        if target == "background":
            ax.set_ylim(0.0, 1.05)
        elif target == "state":
            ax.axhline(1.0, color="grey", linestyle=":", linewidth=1.0)  # predicting the mean
        ax.set_xticks(x)
        ax.set_xticklabels([f"{r.method} (n={r.seeds})" for r in panel], fontsize=8, rotation=40, ha="right",
                           rotation_mode="anchor")
        _, title, ylabel = PROBE_METRICS[target]
        ax.set_title(f"{suite + ': ' if suite else ''}{title}", fontsize=10)
        ax.set_ylabel(f"{ylabel} (mean over seeds, 95% CI)", fontsize=8)
        ax.spines[["top", "right"]].set_visible(False)
        ax.grid(True, axis="y", alpha=0.3)
    fig.tight_layout()
    return _save(fig, out_path)


def _maps_file(store, run) -> Path:
    artifacts = store.artifacts(run.id, kind=MAPS_KIND)
    if not artifacts:
        raise BadInput(f"run {run.id} has no saliency maps ({MAPS_KIND} artifact)")
    path = Path(artifacts[-1].path)
    if not path.exists():
        raise BadInput(f"the saliency maps of run {run.id} are gone: {path}")
    return path


def saliency_runs(store, run_ids: Optional[Sequence[int]] = None) -> list:
    """The saliency runs to lay side by side: those named, or by default the latest completed saliency
    run of each method that shows the same frames, with the same reduction, as the latest saliency run of all."""
    if run_ids:
        runs = store.list_runs(ids=run_ids)
        missing = sorted(set(int(i) for i in run_ids) - {r.id for r in runs})
        if missing:
            raise BadInput(f"no run with id {', '.join(map(str, missing))} in {store.display_url}")
        wrong = [r.id for r in runs if r.kind != PROBE_KIND or r.config.get("target") != SALIENCY_TARGET]
        if wrong:
            raise BadInput(f"run {', '.join(map(str, wrong))} is not a saliency run (tarp saliency makes them)")
        return runs
    runs = [r for r in store.list_runs(kind=PROBE_KIND, status=COMPLETED)
            if r.config.get("target") == SALIENCY_TARGET and store.artifacts(r.id, kind=MAPS_KIND)]
    if not runs:
        raise BadInput("no saliency runs in the store; run `tarp saliency --encoder <run>` first")
    latest = np.load(_maps_file(store, runs[-1]))["frames"]
    reduce = runs[-1].config.get("reduce")
    chosen = {}
    for run in reversed(runs):
        if (run.method not in chosen and run.config.get("reduce") == reduce
                and np.array_equal(np.load(_maps_file(store, run))["frames"], latest)):
            chosen[run.method] = run
    return sorted(chosen.values(), key=lambda r: r.id)


def plot_saliency(store, run_ids: Optional[Sequence[int]], out_path, max_frames: int = MAX_SALIENCY_FRAMES) -> Path:
    """Methods side by side on the same frames, as the paper's figure 6: a row per frame, the frame in
    the first column, then one column per saliency run (each drawn on its own scale: the 99th
    percentile of its maps is full heat). BadInput when the runs show different frames."""
    from matplotlib.figure import Figure

    from tarp_core.analysis.saliency import display_scale, draw_frame, draw_overlay

    runs = saliency_runs(store, run_ids)
    loaded = [(run, np.load(_maps_file(store, run))) for run in runs]
    frames = loaded[0][1]["frames"]
    for run, maps in loaded[1:]:
        if run.config.get("reduce") != loaded[0][0].config.get("reduce"):
            raise BadInput(f"saliency runs {loaded[0][0].id} and {run.id} use different reductions "
                           f"({loaded[0][0].config.get('reduce')}, {run.config.get('reduce')}); run tarp saliency "
                           "with the same --reduce for every encoder")
        if not np.array_equal(maps["frames"], frames):
            raise BadInput(f"saliency runs {loaded[0][0].id} and {run.id} show different frames; run tarp saliency "
                           "with the same --data, --frames and --seed for every encoder")
    order = {m: i for i, m in enumerate(legend_order(sorted({r.method or "" for r in runs})))}
    loaded.sort(key=lambda item: (order[item[0].method or ""], item[0].id))
    n_frames, n_cols = min(len(frames), int(max_frames)), len(loaded) + 1
    fig = Figure(figsize=(1.9 * n_cols, 1.9 * n_frames + 0.4), dpi=100)
    for c, (run, maps) in enumerate(loaded):
        scale = display_scale(maps["maps"])
        for f in range(n_frames):
            if c == 0:
                ax = fig.add_subplot(n_frames, n_cols, f * n_cols + 1)
                draw_frame(ax, frames[f])
                if f == 0:
                    ax.set_title("frame", fontsize=9)
            ax = fig.add_subplot(n_frames, n_cols, f * n_cols + c + 2)
            draw_overlay(ax, frames[f], maps["maps"][f], scale)
            if f == 0:
                ax.set_title(f"{run.method} (run {run.id})", fontsize=9)
    fig.tight_layout()
    return _save(fig, out_path)
