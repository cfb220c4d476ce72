"""A saliency run: where a frozen encoder looks, drawn over seeded frames (a probe run, target saliency).

    outcome = run(SaliencySpec(encoder="3", frames=8), store)

The PNG and the raw maps go to <workspace>/reports/saliency/ unless `out` names the folder. With
`reuse`, a completed saliency run of this spec's key whose files are still here is reused.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import List, Optional, Tuple

from tarp_core.progress import ProgressFn, no_progress
from tarp_core.runs.probe import analysis_input, data_suite, input_files
from tarp_core.runs.spec import ComputeOptions, Outcome, finished_run, spec_key

DEFAULT_OUT = os.path.join("reports", "saliency")


@dataclass(frozen=True)
class SaliencySpec(ComputeOptions):
    encoder: str                       # pretrain run id, encoder checkpoint file, scratch, file:PATH, plugin:NAME
    data: Tuple[str, ...] = ()         # dataset files or folders (default: the encoder's pretraining data)
    frames: int = 8
    seed: int = 0
    reduce: str = "jacobian"
    out: str = DEFAULT_OUT             # folder of the PNG and the maps (relative: under the workspace)

    kind = "saliency"
    TUPLE_FIELDS = ("data",)


def key(spec: SaliencySpec, store, files: Optional[List[str]] = None, register: bool = True) -> str:
    from tarp_core.analysis.saliency import SALIENCY_TARGET
    from tarp_core.external_encoders import identity

    files = input_files(spec, store) if files is None else files
    config = {"target": SALIENCY_TARGET, "frames": int(spec.frames), "seed": int(spec.seed), "reduce": spec.reduce,
              "encoder": str(spec.encoder), **identity(spec.encoder)}
    return spec_key("probe", None, data_suite(files, store), None, int(spec.seed), config, files, store, register)


def _files_present(store, record) -> bool:
    artifacts = store.artifacts(record.id)
    return bool(artifacts) and all(os.path.isfile(a.path) for a in artifacts)


def run(spec: SaliencySpec, store, progress: ProgressFn = no_progress) -> Outcome:
    """Draw the maps (or, with `reuse`, find them); the outcome's result is saliency_summary of the run."""
    from tarp_core.analysis.saliency import REDUCTIONS, saliency_summary
    from tarp_core.devices import resolve_device
    from tarp_core.errors import unknown

    resolve_device(spec.device)  # a missing GPU is refused before anything starts
    if spec.reduce not in REDUCTIONS:
        raise unknown("saliency reduction", spec.reduce, REDUCTIONS)
    files = input_files(spec, store)
    status, run_id = "reused", None
    if spec.reuse:
        run_id = finished_run(store, key(spec, store, files), lambda record: _files_present(store, record))
    if run_id is None:
        status = "done"
        run_id = _saliency(spec, store, files, progress)
    return Outcome(run_id, status, saliency_summary(store, run_id))


def _saliency(spec: SaliencySpec, store, files: List[str], progress: ProgressFn) -> int:
    """One saliency run (kind "probe", target "saliency"), its PNG and maps under `out`; bad input is
    refused before the run starts. Returns its id."""
    from tarp_core.analysis.saliency import saliency, saliency_config, saliency_frames
    from tarp_core.data.offline import register_datasets
    from tarp_core.devices import describe_device, resolve_device
    from tarp_core.errors import BadInput

    if spec.frames < 1:
        raise BadInput(f"--frames must be at least 1, got {spec.frames}")
    inp = analysis_input(spec, store, files, seed=spec.seed, progress=progress)
    chosen = saliency_frames(inp, spec.frames, spec.seed)
    config = {**saliency_config(inp, spec.frames, spec.seed, spec.reduce),
              **describe_device(resolve_device(spec.device))}
    dataset_ids = register_datasets(store, inp.files)
    with store.run(kind="probe", method=inp.method, suite=inp.suite, seed=int(spec.seed), config=config,
                   parent_id=inp.parent_run) as active:
        for dataset_id in dataset_ids:
            active.use_dataset(dataset_id)
        saliency(inp, active, chosen, reduce=spec.reduce, seed=spec.seed, out_dir=spec.path(spec.out),
                 threads=spec.threads, progress=progress, device=spec.device)
    return active.id
