"""A probe run: an MLP trained on a frozen encoder's features to predict the state or the background.

    outcome = run(ProbeSpec(encoder="3", target="state", overrides={"steps": 200}), store)

The data default to the datasets the encoder's pretrain run read (for `scratch`: the suite's
defaults under <workspace>/datasets/). With `reuse`, a completed probe of this spec's key is reused.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple

from tarp_core.paths import DATASETS
from tarp_core.progress import ProgressFn, no_progress
from tarp_core.runs.spec import ComputeOptions, Outcome, finished_run, spec_key


@dataclass(frozen=True)
class ProbeSpec(ComputeOptions):
    encoder: str                       # pretrain run id, encoder checkpoint file, scratch, file:PATH, plugin:NAME
    target: str                        # state | background
    data: Tuple[str, ...] = ()         # dataset files or folders (default: the encoder's pretraining data)
    overrides: Dict = field(default_factory=dict)  # steps, seed, batch_size, lr, ...

    kind = "probe"
    TUPLE_FIELDS = ("data",)


def input_files(spec, store) -> List[str]:
    """The dataset files an analysis spec (probe, saliency) reads, absolute."""
    from pathlib import Path

    from tarp_core.analysis.inputs import analysis_files

    data = [str(spec.path(d)) for d in spec.data] or None
    files = analysis_files(store, spec.encoder, data, scratch_files=lambda: _scratch_files(spec))[0]
    return [str(Path(f).resolve()) for f in files]


def _scratch_files(spec) -> List[str]:
    """A scratch encoder's default data: the suite's default datasets under <workspace>/datasets/."""
    from tarp_core.data.offline import default_datasets, default_suite
    from tarp_core.envs import get_suite

    root = str(spec.path(DATASETS))
    return default_datasets(get_suite(default_suite(root)), root=root)


def analysis_input(spec, store, files: List[str], seed: int, progress: ProgressFn = no_progress):
    """The encoder of an analysis spec and the data `files` it is analysed on (AnalysisInput); a scratch
    encoder on files that record no frame stack takes their suite's."""
    from tarp_core.analysis.inputs import SCRATCH, load_analysis_input
    from tarp_core.envs import get_suite

    frame_stack = get_suite(data_suite(files)).frame_stack if str(spec.encoder) == SCRATCH else None
    return load_analysis_input(store, spec.encoder, files, seed=seed, progress=progress,
                               default_frame_stack=frame_stack)


def data_suite(files: List[str], store=None) -> str:
    """The suite of the data: as the store registered the first file, else as the file says."""
    from tarp_core.data.hdf5 import validate_dataset

    record = store.get_dataset(str(files[0])) if store is not None else None
    return record.suite if record is not None else validate_dataset(files[0])["suite"]


def key(spec: ProbeSpec, store, files: Optional[List[str]] = None, register: bool = True) -> str:
    from tarp_core.analysis.probe import probe_config
    from tarp_core.external_encoders import identity

    files = input_files(spec, store) if files is None else files
    config = {**probe_config(spec.target, spec.overrides), "encoder": str(spec.encoder), **identity(spec.encoder)}
    return spec_key("probe", None, data_suite(files, store), None, int(config["seed"]), config, files, store,
                    register)


def run(spec: ProbeSpec, store, progress: ProgressFn = no_progress) -> Outcome:
    """Probe (or, with `reuse`, find the completed probe of this key); the outcome's result is
    tarp_core.analysis.probe.probe_summary of the run."""
    from tarp_core.analysis.probe import probe_config, probe_summary
    from tarp_core.devices import resolve_device

    resolve_device(spec.device)  # a missing GPU is refused before anything starts
    probe_config(spec.target, spec.overrides)  # an unknown target or hyperparameter, before anything is read
    files = input_files(spec, store)
    status, run_id = "reused", None
    if spec.reuse:
        run_id = finished_run(store, key(spec, store, files))  # its output is metrics
    if run_id is None:
        status = "done"
        run_id = _probe(spec, store, files, progress)
    return Outcome(run_id, status, probe_summary(store, run_id))


def _probe(spec: ProbeSpec, store, files: List[str], progress: ProgressFn) -> int:
    """One probe run of kind "probe" (method: the encoder's, parent: its pretrain run); bad input is
    refused before the run starts. Returns its id."""
    from tarp_core.analysis.probe import probe, probe_config, probe_run_config, probe_split
    from tarp_core.data.offline import register_datasets
    from tarp_core.devices import describe_device, resolve_device

    config = probe_config(spec.target, spec.overrides)
    inp = analysis_input(spec, store, files, seed=config["seed"], progress=progress)
    split = probe_split(inp, spec.target, config)
    dataset_ids = register_datasets(store, inp.files)
    recorded = {**probe_run_config(inp, config), **describe_device(resolve_device(spec.device))}
    with store.run(kind="probe", method=inp.method, suite=inp.suite, seed=int(config["seed"]),
                   config=recorded, parent_id=inp.parent_run) as active:
        for dataset_id in dataset_ids:
            active.use_dataset(dataset_id)
        probe(inp, spec.target, config, active, split, threads=spec.threads, progress=progress, device=spec.device)
    return active.id
