"""A pretraining run: one objective on offline dataset files, to an encoder checkpoint.

    outcome = run(PretrainSpec("tarp-bc", suite="dmc", data=("datasets/dmc",), overrides={"steps": 400}), store)

The data defaults to the suite's pretrain-task files under <workspace>/datasets/; checkpoints go to
<workspace>/checkpoints/pretrain-<run id>/ unless `out` names the folder. With `reuse`, a completed
run of this spec's key whose encoder file is still here is the outcome ("reused"), and an unfinished
one (interrupted, failed, abandoned) continues from its checkpoint in the same run.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Tuple

from tarp_core.paths import DATASETS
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
    root = spec.path(DATASETS)
    return default_datasets(get_suite(spec.suite or default_suite(root)), root=root)


def resolved(spec: PretrainSpec, files: List[str]) -> Tuple[str, Dict]:
    """(suite name, config) as the run records them."""
    from tarp_core.objectives import pretrain_config
    from tarp_core.data.hdf5 import validate_dataset
    from tarp_core.envs import get_suite

    suite = get_suite(spec.suite or validate_dataset(files[0])["suite"]).name  # the suite of the data, if not named
    return suite, pretrain_config(spec.method, suite, spec.overrides)


def key(spec: PretrainSpec, store=None, files: Optional[List[str]] = None, register: bool = True) -> str:
    files = input_files(spec) if files is None else files
    suite, config = resolved(spec, files)
    return spec_key("pretrain", spec.method, suite, None, int(config["seed"]), config, files, store, register)


def dry_run(spec: PretrainSpec, store) -> Dict:
    """What `run(spec)` would do, its data checked as a run checks it, recording nothing: its key, the config
    the run records (with the device the trainer describes), the datasets it reads and what the store holds
    of the key (`stored_state`)."""
    from tarp_core.data.offline import dataset_attrs
    from tarp_core.devices import describe_device, resolve_device
    from tarp_core.envs import get_suite
    from tarp_core.errors import BadInput
    from tarp_core.objectives import check_method
    from tarp_core.runs.spec import stored_state

    check_method(spec.method)
    files = input_files(spec)
    if not files:
        raise BadInput("no dataset files given")
    suite, config = resolved(spec, files)
    refuse_bad_data(config, get_suite(suite), dataset_attrs(files))
    this_key = key(spec, store, files, register=False)
    recorded = {**config, **describe_device(resolve_device(config["device"]))}
    return {"kind": "pretrain", "method": spec.method, "suite": suite, "seed": int(config["seed"]), "key": this_key,
            "config": recorded, "datasets": [str(f) for f in files], **stored_state(store, this_key)}


def refuse_bad_data(config: Dict, suite_spec, attrs: Dict[str, dict]) -> None:
    """BadInput for a sampling the trainer does not know, or data of the suite's target tasks that the
    config does not allow."""
    from tarp_core.data.offline import SAMPLING, refuse_target_data
    from tarp_core.errors import unknown

    if config["sampling"] not in SAMPLING:
        raise unknown("sampling", config["sampling"], SAMPLING)
    refuse_target_data(suite_spec, attrs, allow=bool(config["allow_target_data"]))


def finished(spec: PretrainSpec, store, files: Optional[List[str]] = None) -> Optional[int]:
    """The completed run of this spec's key whose encoder file is still here, or None."""
    return finished_run(store, key(spec, store, files), checkpoint_present)


def run(spec: PretrainSpec, store, progress: ProgressFn = no_progress) -> Outcome:
    """Pretrain (or, with `reuse`, find or continue the run of this key); the result is
    {"run_id", "method", "suite", "tasks", "datasets", "steps", "metrics", "validation", "validation_episodes",
    "samples_per_s", "checkpoint", "dataset_steps", "resumed", "image_size", "frame_stack"} ("validation": the
    last held-out metrics with config `validation` > 0, else {}) (the encoder's input: the data's image size
    and recorded frame stack), or for a reused run {"run_id", "checkpoint"}."""
    from tarp_core.errors import BadInput
    from tarp_core.objectives import check_method

    check_method(spec.method)
    files = input_files(spec)
    if not files:
        raise BadInput("no dataset files given")
    root = spec.path("checkpoints")
    folder = spec.path(spec.out) if spec.out is not None else None
    if spec.reuse:
        this_key = key(spec, store, files)
        found = finished_run(store, this_key, checkpoint_present)
        if found is not None:
            return Outcome(found, "reused", {"run_id": found, "checkpoint": store.get_run(found).checkpoint_path})
        if folder is None:
            folder = _unfinished_folder(store, this_key, root)
    result = _pretrain(store, spec.method, files, spec.suite, spec.overrides, folder, root, progress)
    return Outcome(result["run_id"], "done", result)


def _pretrain(store, method: str, files, suite: Optional[str], overrides: Dict, folder, root,
              progress: ProgressFn) -> Dict:
    """One pretrain run from dataset files to encoder checkpoint, recorded in `store`.

    Loads the files (suite from `suite` or the files), resolves the config
    (`objectives.pretrain_config(method, suite, overrides)`), refuses data the method cannot use and data
    of the suite's target tasks (unless config allow_target_data) before a run starts,
    registers unknown files, and trains (tarp_core.objectives.trainer.train). Checkpoints go to
    `folder`: one holding the files of an unfinished pretrain run of this store with this config and
    these datasets is resumed in that same run; one holding any other run's files is refused
    (BadInput). With `folder` None: <root>/pretrain-<run id>/, or <root>/pretrain-<run id>-<store uid>/
    when the former holds another store's files (run ids start at 1 in every store).
    """
    from tarp_core import checkpoint_identity as ownership
    from tarp_core.objectives import pretrain_config
    from tarp_core.data.offline import (OfflineData, dataset_attrs, find_datasets, recorded_frame_stack,
                                        register_datasets)
    from tarp_core.envs import get_suite
    from tarp_core.errors import BadInput
    from tarp_core.objectives import check_method, make_objective
    from tarp_core.objectives.trainer import saved_identity, train

    objective_class = check_method(method)
    files = find_datasets(files)
    if not files:
        raise BadInput("no dataset files given")
    attrs = dataset_attrs(files)  # every file's attributes, read once, before its frames are
    suite_spec = get_suite(suite or attrs[str(files[0])]["suite"])
    config = pretrain_config(method, suite_spec.name, overrides or {})
    refuse_bad_data(config, suite_spec, attrs)
    folder = Path(folder) if folder is not None else None
    resume_id = None
    if folder is not None:
        resume_id = ownership.owner_to_resume(store, saved_identity(folder), config, folder, "pretrain")
    data = OfflineData.load(files, frame_stack=recorded_frame_stack(attrs, suite_spec.frame_stack),
                            gamma=objective_class.data_gamma(config), progress=progress)
    info = data.info
    if info.suite != suite_spec.name:
        raise BadInput(f"the env is {suite_spec.name} but the datasets are from suite {info.suite}: {', '.join(files)}")
    objective = make_objective(method, config, info)  # the heads of every task and action the data holds
    held_out = None
    if config["validation"] > 0:  # the episodes held out are the seed's; training never samples them
        data, held_out = data.holdout(float(config["validation"]), int(config["seed"]))

    dataset_ids = register_datasets(store, files)
    if resume_id is not None:
        used = sorted(d.id for d in store.run_datasets(resume_id))
        if used != sorted(set(dataset_ids)):
            raise BadInput(f"{folder} holds the files of pretrain run {resume_id}, which trained on other datasets; "
                           f"give it the same --data to continue it, or use another folder")
        active = store.resume_run(resume_id, config=config)  # the same config (threads aside)
    else:
        active = store.start_run(kind="pretrain", method=method, suite=suite_spec.name, seed=int(config["seed"]),
                                 config=config)
    with active as run_:
        for dataset_id in dataset_ids:
            run_.use_dataset(dataset_id)
        if folder is None:
            folder = _fresh_default_folder(store, run_.id, root)
        try:
            result = train(objective, data, config, run=run_, checkpoint_dir=folder, progress=progress,
                           held_out=held_out)
        except KeyboardInterrupt as err:
            err.add_note(f"run {run_.id} interrupted; to continue it from its last checkpoint, run the same "
                         f"command again with --out {folder}")
            raise
    return {"run_id": run_.id, "method": method, "suite": suite_spec.name, "tasks": list(info.tasks),
            "datasets": [str(f) for f in files], "dataset_steps": info.steps, "steps": result["steps"],
            "metrics": result["metrics"], "validation": result["validation"],
            "validation_episodes": held_out.info.episodes if held_out is not None else 0,
            "samples_per_s": result["samples_per_s"],
            "checkpoint": result["checkpoint"], "resumed": resume_id is not None,
            "image_size": info.image_size, "frame_stack": info.frame_stack}


def default_folders(store, run_id: int, root):
    """The two default checkpoint folders of pretrain run `run_id`: <root>/pretrain-<id>/ and, for when
    that one holds another store's files, <root>/pretrain-<id>-<store uid>/."""
    from tarp_core import checkpoint_identity as ownership
    from tarp_core.encoders import default_checkpoint_dir

    folder = default_checkpoint_dir(run_id, root)
    uid = ownership.store_uid(store) or "local"
    return folder, folder.with_name(f"{folder.name}-{uid[:8]}")


def _fresh_default_folder(store, run_id: int, root) -> Path:
    """The first free of `default_folders`; BadInput when both are taken."""
    from tarp_core.checkpoint_identity import folder_is_free
    from tarp_core.errors import BadInput

    folder, fresh = default_folders(store, run_id, root)
    if folder_is_free(folder):
        return folder
    if folder_is_free(fresh):
        return fresh
    raise BadInput(f"{folder} and {fresh} both hold another run's files; move them aside or pass --out")


def _unfinished_folder(store, this_key: str, root):
    """The checkpoint folder of an unfinished run of this key (its worker died, or Ctrl-C), to continue
    it; None when there is none (or it left no checkpoint)."""
    from tarp_core.checkpoint_identity import folder_is_free
    from tarp_core.store import RESUMABLE_STATUSES

    unfinished = store.find_by_key(this_key, RESUMABLE_STATUSES)
    if unfinished is None:
        return None
    return next((f for f in default_folders(store, unfinished.id, root) if not folder_is_free(f)), None)
