"""A pretraining run: one objective on offline dataset files, to an encoder checkpoint.

    outcome = run(PretrainSpec("tarp-bc", suite="dmc", data=("datasets/dmc",), overrides={"steps": 400}), store)

The data defaults to the suite's pretrain-task files under <workspace>/datasets/; checkpoints go to
<workspace>/checkpoints/pretrain-<run id>/ unless `out` names the folder. With `reuse`, a completed
run of this spec's key whose encoder file is still here is the outcome ("reused"), and an unfinished
one (interrupted, failed, abandoned) continues from its checkpoint in the same run.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple

from tarp_core.progress import ProgressFn, no_progress
from tarp_core.runs.spec import Outcome, RunOptions, checkpoint_present, finished_run, spec_key


@dataclass(frozen=True)
class PretrainSpec(RunOptions):
    method: str
    suite: Optional[str] = None        # default: the suite of the data
    data: Tuple[str, ...] = ()         # dataset files or folders; () = the suite's defaults under the workspace
    overrides: Dict = field(default_factory=dict)  # --set values, steps, seed, threads, device
    out: Optional[str] = None          # the checkpoint folder (relative: under the workspace)

    kind = "pretrain"
    TUPLE_FIELDS = ("data",)


def input_files(spec: PretrainSpec) -> List[str]:
    """The dataset files the run reads, under the workspace unless named absolutely."""
    from tarp_core.data.offline import default_datasets, default_suite, find_datasets
    from tarp_core.envs import get_suite

    if spec.data:
        return find_datasets([str(spec.path(d)) for d in spec.data])
    root = spec.path("datasets")
    return default_datasets(get_suite(spec.suite or default_suite(root)), root=root)


def resolved(spec: PretrainSpec, files: List[str]) -> Tuple[str, Dict]:
    """(suite name, config) as the run records them."""
    from tarp_core.config import pretrain_config
    from tarp_core.data.hdf5 import validate_dataset
    from tarp_core.envs import get_suite

    suite = get_suite(spec.suite or validate_dataset(files[0])["suite"]).name
    return suite, pretrain_config(spec.method, suite, spec.overrides)


def key(spec: PretrainSpec, store=None, files: Optional[List[str]] = None) -> str:
    files = input_files(spec) if files is None else files
    suite, config = resolved(spec, files)
    return spec_key("pretrain", spec.method, suite, None, int(config["seed"]), config, files, store)


def finished(spec: PretrainSpec, store, files: Optional[List[str]] = None) -> Optional[int]:
    """The completed run of this spec's key whose encoder file is still here, or None."""
    return finished_run(store, key(spec, store, files), checkpoint_present)


def run(spec: PretrainSpec, store, progress: ProgressFn = no_progress) -> Outcome:
    """Pretrain (or, with `reuse`, find or continue the run of this key); the result is
    tarp_core.objectives.trainer.pretrain's dict ({"run_id", "checkpoint", ...}), or for a reused run
    {"run_id", "checkpoint"}."""
    from tarp_core.errors import BadInput
    from tarp_core.objectives import check_method
    from tarp_core.objectives.trainer import pretrain

    check_method(spec.method)
    files = input_files(spec)
    if not files:
        raise BadInput("no dataset files given")
    root = spec.path("checkpoints")
    folder = spec.path(spec.out) if spec.out is not None else None
    if spec.reuse:
        found = finished(spec, store, files)
        if found is not None:
            return Outcome(found, "reused", {"run_id": found, "checkpoint": store.get_run(found).checkpoint_path})
        if folder is None:
            folder = _unfinished_folder(store, key(spec, store, files), root)
    result = pretrain(store, spec.method, files, suite=spec.suite, overrides=spec.overrides, checkpoint_dir=folder,
                      progress=progress, checkpoint_root=root)
    return Outcome(result["run_id"], "done", result)


def _unfinished_folder(store, this_key: str, root):
    """The checkpoint folder of an unfinished run of this key (its worker died, or Ctrl-C), to continue
    it; None when there is none (or it left no checkpoint)."""
    from tarp_core.checkpoint_identity import folder_is_free
    from tarp_core.objectives.trainer import default_folders
    from tarp_core.store import RESUMABLE_STATUSES

    unfinished = store.find_by_key(this_key, RESUMABLE_STATUSES)
    if unfinished is None:
        return None
    return next((f for f in default_folders(store, unfinished.id, root) if not folder_is_free(f)), None)
