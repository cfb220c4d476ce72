"""The one pretraining loop, shared by every objective.

Each step: a uint8 batch from the sampler, random-shift augmentation of the
objective's image entries, loss, backward, Adam step, `after_step()`. Metrics are
averaged over `log_every` steps and logged to the run; a non-finite loss stops the
run with an error naming the step (nothing non-finite is logged). Every
`checkpoint_every` steps the full training state (objective, optimiser, step, RNG
states) is written to `checkpoint_dir/train-<step>.pt`, and training resumes from
the latest such file found there. At the end the encoder checkpoint is written
(`checkpoint_dir/encoder.pt`) and recorded on the run.
"""

import math
import re
import time
from collections import defaultdict
from pathlib import Path
from typing import Dict, Optional

import torch

from tarp_core.encoders import ENCODER_FILE, atomic_save, default_checkpoint_dir, save_encoder
from tarp_core.errors import BadInput, TarpError
from tarp_core.objectives.augment import random_shift
from tarp_core.objectives.base import Objective
from tarp_core.progress import ProgressFn, no_progress

_TRAIN_FILE = re.compile(r"^train-(\d+)\.pt$")


class TrainingDiverged(TarpError):
    """The loss (or a metric) became NaN or infinite; the message names the step."""


def latest_training_checkpoint(checkpoint_dir) -> Optional[Path]:
    """The training checkpoint with the highest step in `checkpoint_dir`, or None."""
    folder = Path(checkpoint_dir)
    if not folder.is_dir():
        return None
    found = [(int(m.group(1)), p) for p in folder.iterdir() if (m := _TRAIN_FILE.match(p.name))]
    return max(found)[1] if found else None


def _save_training_state(folder: Path, objective, optimizer, generator, step: int, config: Dict,
                         metrics: Dict) -> Path:
    path = atomic_save({"objective": objective.state_dict(), "optimizer": optimizer.state_dict(),
                        "step": step, "generator": generator.get_state(), "torch_rng": torch.get_rng_state(),
                        "method": objective.name, "tasks": list(objective.info.tasks), "config": dict(config),
                        "metrics": dict(metrics)},
                       folder / f"train-{step:08d}.pt")
    for old in folder.iterdir():  # keep only the newest training state
        m = _TRAIN_FILE.match(old.name)
        if m and int(m.group(1)) != step:
            old.unlink(missing_ok=True)
    return path


def _restore_training_state(path: Path, objective, optimizer, generator):
    """Load a training checkpoint into the objective, optimiser and generator; returns (step, last metrics)."""
    state = torch.load(path, map_location="cpu", weights_only=True)
    if state.get("method") != objective.name:
        raise BadInput(f"{path} is a training checkpoint of {state.get('method')}, not {objective.name}; "
                       f"use another checkpoint folder")
    objective.load_state_dict(state["objective"])
    optimizer.load_state_dict(state["optimizer"])
    generator.set_state(state["generator"])
    torch.set_rng_state(state["torch_rng"])
    return int(state["step"]), dict(state.get("metrics", {}))


def train(objective: Objective, sampler, config: Dict, run=None, checkpoint_dir=None,
          progress: ProgressFn = no_progress, resume: bool = True) -> Dict:
    """Train `objective` on batches from `sampler`; returns {"metrics", "checkpoint", "steps", "samples_per_s"}.

    `config` needs steps, batch_size, lr and may set log_every, checkpoint_every, seed,
    threads (torch threads, default 2). `run` is a store run (or None): metrics go to
    `run.log`, the encoder checkpoint to `run.set_checkpoint` and `run.add_artifact`.
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(int(config.get("threads", 2)))
    try:
        return _train(objective, sampler, config, run, checkpoint_dir, progress, resume)
    finally:
        torch.set_num_threads(threads)


def _train(objective, sampler, config, run, checkpoint_dir, progress, resume) -> Dict:
    steps = int(config["steps"])
    batch_size = int(config["batch_size"])
    log_every = max(1, int(config.get("log_every", 100)))
    checkpoint_every = int(config.get("checkpoint_every", 0))
    run_id = getattr(run, "id", None)
    folder = Path(checkpoint_dir) if checkpoint_dir is not None else default_checkpoint_dir(run_id or "local")
    folder.mkdir(parents=True, exist_ok=True)
    phase = f"pretrain {objective.name}"
    shift, shift_probability = objective.augmentation
    sample_kwargs = objective.sample_kwargs

    generator = torch.Generator().manual_seed(int(config.get("seed", 0)))
    optimizer = torch.optim.Adam([p for p in objective.parameters() if p.requires_grad], lr=float(config["lr"]))
    step, logged = 0, {}
    latest = latest_training_checkpoint(folder) if resume else None
    if latest is not None:
        step, logged = _restore_training_state(latest, objective, optimizer, generator)

    objective.train()
    sums: Dict[str, float] = defaultdict(float)
    count = 0
    shown: Dict[str, float] = {}
    start, start_step = time.perf_counter(), step
    window_start = start
    progress(phase, step, steps)
    while step < steps:
        batch = sampler.sample(batch_size, generator, **sample_kwargs)
        for key in objective.image_keys:
            batch[key] = random_shift(batch[key], shift, generator, shift_probability)
        loss, metrics = objective.loss(batch)
        value = float(loss.detach())
        bad = [k for k, v in metrics.items() if not math.isfinite(v)]
        if not math.isfinite(value) or bad:
            what = f"loss {value}" if not math.isfinite(value) else f"metric {bad[0]} {metrics[bad[0]]}"
            raise TrainingDiverged(f"{objective.name} diverged at step {step + 1}: {what}")
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        objective.after_step()
        step += 1

        sums["loss"] += value
        for k, v in metrics.items():
            sums[k] += v
        count += 1
        if step % log_every == 0 or step == steps:
            now = time.perf_counter()
            logged = {k: v / count for k, v in sums.items()}
            logged["samples_per_s"] = count * batch_size / max(now - window_start, 1e-9)
            window_start = now
            if run is not None:
                run.log(step, logged)
            sums, count = defaultdict(float), 0
            shown = {"loss": logged["loss"]}
            if objective.headline in logged:
                shown[objective.headline] = logged[objective.headline]
        progress(phase, step, steps, **(shown or {"loss": value}))
        if checkpoint_every and step % checkpoint_every == 0 and step < steps:
            _save_training_state(folder, objective, optimizer, generator, step, config, logged)

    _save_training_state(folder, objective, optimizer, generator, step, config, logged)
    encoder_path = save_encoder(folder / ENCODER_FILE, objective.encoder, objective.name, run_id,
                                objective.checkpoint_extras())
    if run is not None:
        run.set_checkpoint(encoder_path)
        run.add_artifact("checkpoint", encoder_path)
    elapsed = time.perf_counter() - start
    return {"metrics": logged, "checkpoint": str(encoder_path), "steps": step,
            "samples_per_s": (step - start_step) * batch_size / elapsed if step > start_step and elapsed > 0 else None}


def pretrain(store, method: str, files, suite: Optional[str] = None, overrides: Optional[Dict] = None,
             checkpoint_dir=None, progress: ProgressFn = no_progress) -> Dict:
    """One pretrain run from dataset files to encoder checkpoint, recorded in `store`.

    Loads the files (suite from `suite` or the files), resolves the config
    (`pretrain_config(method, suite, overrides)`), refuses data the method cannot use and
    data of the suite's target tasks (unless config allow_target_data) before a run starts, registers unknown files, and trains. Checkpoints go to
    `checkpoint_dir` (default checkpoints/pretrain-<run id>/; an existing one is resumed).
    Returns {"run_id", "method", "suite", "tasks", "datasets", "steps", "metrics",
    "samples_per_s", "checkpoint", "dataset_steps"}.
    """
    from tarp_core.config import pretrain_config
    from tarp_core.data.hdf5 import validate_dataset
    from tarp_core.data.offline import OfflineData, find_datasets, refuse_target_data, register_datasets
    from tarp_core.envs import get_suite
    from tarp_core.objectives import check_method, make_objective

    objective_class = check_method(method)
    files = find_datasets(files)
    if not files:
        raise BadInput("no dataset files given")
    spec = get_suite(suite or validate_dataset(files[0])["suite"])
    config = pretrain_config(method, spec.name, overrides or {})
    refuse_target_data(spec, files, allow=bool(config["allow_target_data"]))
    data = OfflineData.load(files, frame_stack=spec.frame_stack, gamma=objective_class.data_gamma(config),
                            progress=progress)
    info = data.info
    if info.suite != spec.name:
        raise BadInput(f"the env is {spec.name} but the datasets are from suite {info.suite}: {', '.join(files)}")
    objective = make_objective(method, config, info)

    dataset_ids = register_datasets(store, files)
    with store.run(kind="pretrain", method=method, suite=spec.name, seed=int(config["seed"]), config=config) as run:
        for dataset_id in dataset_ids:
            run.use_dataset(dataset_id)
        folder = Path(checkpoint_dir) if checkpoint_dir is not None else default_checkpoint_dir(run.id)
        try:
            result = train(objective, data, config, run=run, checkpoint_dir=folder, progress=progress)
        except KeyboardInterrupt as err:
            err.add_note(f"run {run.id} interrupted; to continue from its last checkpoint, run it again "
                         f"with --out {folder}")
            raise
    return {"run_id": run.id, "method": method, "suite": spec.name, "tasks": list(info.tasks),
            "datasets": [str(f) for f in files], "dataset_steps": info.steps, "steps": result["steps"],
            "metrics": result["metrics"], "samples_per_s": result["samples_per_s"],
            "checkpoint": result["checkpoint"]}
