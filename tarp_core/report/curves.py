"""Learning curves of transfer runs, read from the store, grouped by method and aligned across seeds.

A transfer run logs its learning curve as the metric `eval/return` at step = environment steps.
Curves are grouped by (suite, task, method label); the label is the run's method, with what differs
from the default setting in brackets (style.variant_label): "tarp-bc (finetuned)" when its config says
the encoder was finetuned, "tarp-bc (sqil)" when its config's "algo" is not the suite's default
(runs without the key used the default, SAC or PPO). When the runs differ in their distractors'
difficulty (the `@easy|medium|hard|<0..1>` of their config's `distractors` spec), it joins the label
as a data variant: "tarp-bc [hard]", "tarp-bc [difficulty 0]" for a run without one.

Alignment: seeds of one method may have been evaluated at slightly different steps. Each seed is
linearly interpolated onto the *union* of all seeds' evaluation steps, restricted to the span where
every seed has data (from the latest first step to the earliest last step). Nothing is extrapolated,
so a curve and its band are only drawn where all seeds contribute.
"""

from collections import Counter
from dataclasses import dataclass, field
from typing import Iterable, Optional, Sequence

import numpy as np

from tarp_core.errors import BadInput
from tarp_core.report.style import (label_key, variant_label, with_data_variant)

EVAL_KEY = "eval/return"
SPREAD_KEY = "eval/return_std"  # the standard deviation of one evaluation's episodes, logged beside it
TRANSFER_KIND = "transfer"
COMPLETED = "completed"

@dataclass
class SeedCurve:
    """One run's learning curve: strictly increasing steps and finite values."""

    run_id: int
    seed: Optional[int]
    steps: np.ndarray
    values: np.ndarray


@dataclass
class CurveGroup:
    """All runs of one method on one (suite, task).

    `curves` holds the included runs that have data; `statuses` counts every matching run of the
    group, included or not; `excluded` counts those left out because of their status, and
    `no_data` lists included runs that logged no point of the curve.
    """

    suite: str
    task: str
    label: str
    method: str
    finetune: bool = False
    curves: list = field(default_factory=list)
    statuses: Counter = field(default_factory=Counter)
    excluded: Counter = field(default_factory=Counter)
    no_data: list = field(default_factory=list)
    member_runs: Optional[list] = None  # an aggregate over tasks (normalise.py): the runs behind it
    algo: Optional[str] = None  # the downstream algorithm, when the run's config records one

    @property
    def run_ids(self) -> list:
        return list(self.member_runs) if self.member_runs is not None else [c.run_id for c in self.curves]


@dataclass
class AlignedCurves:
    """Seeds interpolated onto one grid: `values` is (n_seeds, len(grid)); empty grid if no overlap."""

    grid: np.ndarray
    values: np.ndarray


def run_label(method: str, config: Optional[dict], mark_raw: bool = False, mark_no_shift: bool = False) -> str:
    """The label a transfer run is grouped and plotted under; with `mark_raw` (a report that holds both
    features protocols), a frozen encoder's raw-features run says so: "atc (raw)"; with `mark_no_shift`
    (one that holds RL-trained encoders with and without the random shift) an unshifted one does:
    "scratch (no shift)"."""
    config = config if isinstance(config, dict) else {}
    return variant_label(method, config.get("algo"), bool(config.get("finetune")),
                         raw=mark_raw and features_protocol(config) == "raw",
                         no_shift=mark_no_shift and shift_protocol(config) == "none")


def shift_protocol(config: Optional[dict]) -> Optional[str]:
    """An RL-trained encoder's augmentation (runs made before it existed had none); None for the others."""
    config = config if isinstance(config, dict) else {}
    if config.get("representation") != "trained":
        return None
    return str(config.get("ppo.augment" if config.get("learner") == "ppo" else "sac.augment", "none"))


def features_protocol(config: Optional[dict]) -> Optional[str]:
    """A frozen transfer's features protocol (runs made before protocols existed had raw features); None for
    the transfers that train their encoder and the oracle's."""
    config = config if isinstance(config, dict) else {}
    if config.get("representation") != "frozen":
        return None
    return str(config.get("features", "raw"))


def difficulty_label(config: Optional[dict]) -> str:
    """A run's distractor difficulty as a label part: 'easy' | 'medium' | 'hard' | 'difficulty <x>' (0: none).
    A spec that no longer parses counts as no difficulty."""
    from tarp_core.envs.distractors import DistractorSpec

    text = (config if isinstance(config, dict) else {}).get("distractors") or "images"
    try:
        spec = DistractorSpec.parse(text)
    except Exception:  # an old or foreign config: the report never fails on it
        return "difficulty 0"
    level = spec.level
    return level if level[0].isalpha() else f"difficulty {level}"


def clean_series(steps, values) -> tuple:
    """Sorted by step, non-finite values dropped, a step logged twice keeps its last value."""
    steps = np.asarray(steps, dtype=np.float64).ravel()
    values = np.asarray(values, dtype=np.float64).ravel()
    keep = np.isfinite(steps) & np.isfinite(values)
    steps, values = steps[keep], values[keep]
    order = np.argsort(steps, kind="stable")
    steps, values = steps[order], values[order]
    if steps.size:
        last_of_each = np.append(steps[1:] != steps[:-1], True)
        steps, values = steps[last_of_each], values[last_of_each]
    return steps, values


def align(curves: Sequence[SeedCurve]) -> AlignedCurves:
    """Interpolate every seed onto the union of their steps inside the span all seeds cover."""
    if not curves:
        return AlignedCurves(np.empty(0), np.empty((0, 0)))
    start = max(float(c.steps[0]) for c in curves)
    end = min(float(c.steps[-1]) for c in curves)
    if end < start:
        return AlignedCurves(np.empty(0), np.empty((len(curves), 0)))
    union = np.unique(np.concatenate([c.steps for c in curves]))
    grid = union[(union >= start) & (union <= end)]
    values = np.stack([interpolate(c, grid) for c in curves])
    return AlignedCurves(grid, values)


def interpolate(curve: SeedCurve, steps) -> np.ndarray:
    """The curve linearly interpolated at `steps` (which must lie inside its span: callers never extrapolate)."""
    return np.interp(np.asarray(steps, dtype=np.float64), curve.steps, curve.values)


def parse_run_ids(text: Optional[str]) -> Optional[list]:
    """`"1,2,3"` -> [1, 2, 3]; None or blank -> None. Anything else is BadInput."""
    if text is None or not text.strip():
        return None
    ids = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        try:
            ids.append(int(part))
        except ValueError:
            raise BadInput(f"bad run id {part!r} in --runs {text!r}; expected integers like 1,2,3") from None
    return ids


def check_reference(groups: Sequence[CurveGroup], reference: str) -> None:
    """BadInput unless some group with a curve is labelled `reference` (the --reference method)."""
    labels = sorted({g.label for g in groups if g.curves}, key=label_key)
    if reference not in labels:
        raise BadInput(f"--reference {reference!r} is not a method of the reported runs; they have: "
                       + ", ".join(labels))


def describe_filters(suite=None, task=None, run_ids=None, include_incomplete=None) -> str:
    """Human-readable filters, for 'no runs match' messages (status only when given)."""
    parts = [f"kind={TRANSFER_KIND}"]
    if suite:
        parts.append(f"suite={suite}")
    if task:
        parts.append(f"task={task}")
    if run_ids:
        parts.append("runs=" + ",".join(str(i) for i in run_ids))
    if include_incomplete is not None:
        parts.append("status=any" if include_incomplete else f"status={COMPLETED}")
    return " ".join(parts)


def group_runs(records: Iterable, series: dict, include_incomplete: bool = False,
               variants: Optional[dict] = None) -> list:
    """Group run records and their (steps, values) series into sorted CurveGroups.

    `series` maps run id -> (steps, values); runs missing from it have no data. `variants` maps run
    id -> a recipe's data variant, which joins the label ("tarp-bc [random]").
    """
    groups = {}
    records = sorted(records, key=lambda r: (r.suite or "", r.task or "", r.method or "", r.seed or 0, r.id))
    levels = {rec.id: difficulty_label(rec.config) for rec in records}
    by_difficulty = len(set(levels.values())) > 1  # the difficulty joins the labels only when runs differ in it
    protocols = {features_protocol(rec.config) for rec in records} - {None}
    mark_raw = len(protocols) > 1  # "(raw)" joins the labels only when the runs hold both protocols
    mark_no_shift = len({shift_protocol(rec.config) for rec in records} - {None}) > 1  # and "(no shift)"
    for rec in records:
        config = rec.config if isinstance(rec.config, dict) else {}
        variant = ", ".join(v for v in ((variants or {}).get(rec.id), levels[rec.id] if by_difficulty else None) if v)
        label = with_data_variant(run_label(rec.method, config, mark_raw, mark_no_shift), variant)
        key = (rec.suite, rec.task, label)
        group = groups.get(key)
        if group is None:
            group = groups[key] = CurveGroup(rec.suite, rec.task, label, rec.method,
                                             finetune=bool(config.get("finetune")), algo=config.get("algo"))
        group.statuses[rec.status] += 1
        if rec.status != COMPLETED and not include_incomplete:
            group.excluded[rec.status] += 1
            continue
        steps, values = clean_series(*series.get(rec.id, ((), ())))
        if steps.size == 0:
            group.no_data.append(rec.id)
            continue
        group.curves.append(SeedCurve(rec.id, rec.seed, steps, values))
    return [groups[k] for k in sorted(groups, key=lambda k: (k[0] or "", k[1] or "", label_key(k[2])))]


def collect_transfer_curves(store, suite: Optional[str] = None, task: Optional[str] = None,
                            run_ids: Optional[Sequence[int]] = None, include_incomplete: bool = False,
                            key: str = EVAL_KEY, variants: Optional[dict] = None) -> list:
    """Transfer runs matching the filters, as CurveGroups (every status is counted; only completed
    runs contribute curves unless `include_incomplete`). An empty list means nothing matched.

    Run ids that are not transfer runs in the store are BadInput.
    """
    records = store.list_runs(kind=TRANSFER_KIND, suite=suite, task=task,
                              ids=list(run_ids) if run_ids else None)
    if run_ids:
        found = {r.id for r in records}
        missing = [i for i in run_ids if i not in found]
        if missing:
            raise BadInput("no transfer run with id " + ", ".join(str(i) for i in missing)
                           + f" (filters: {describe_filters(suite, task)})")
    if not records:
        return []
    wanted = [r.id for r in records if include_incomplete or r.status == COMPLETED]
    series = store.metric_series(wanted, key) if wanted else {}
    return group_runs(records, series, include_incomplete=include_incomplete, variants=variants)
