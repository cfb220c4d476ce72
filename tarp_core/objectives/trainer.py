"""The one pretraining loop, shared by every objective.

Each step: a uint8 batch from the sampler, random-shift augmentation of the
objective's image entries, loss, backward, Adam step, `after_step()`. Metrics are
averaged over `log_every` steps and logged to the run; a non-finite loss stops the
run with an error naming the step (nothing non-finite is logged). Every
`checkpoint_every` steps, and at the first log step after `checkpoint_seconds` of wall time
since the last one (a slow objective, pred-r+o at about one step/s, would otherwise lose
most of a short run to a kill), the full training state (objective, optimiser, step, RNG
states) is written to `checkpoint_dir/train-<step>.pt`, and training resumes from
the latest such file found there. At the end the encoder checkpoint is written
(`checkpoint_dir/encoder.pt`) and recorded on the run.

Every checkpoint carries the identity of the run that wrote it (tarp_core.checkpoint_identity:
the store's uid, the run id, the config's hash), and training continues only a checkpoint
whose identity is its own. `train` takes the store run already open (or None) and its
checkpoint folder; the run layer (tarp_core.runs.pretrain) resolves the suite and config, loads the
data, reopens the store run that wrote an `--out` folder when that run did not complete (so a
killed run resumes as itself), refuses a folder holding any other run's files, and moves a new
run whose default folder holds another store's files to a fresh folder.
"""

import math
import re
import time
from collections import defaultdict
from pathlib import Path
from typing import Dict, Optional

import torch

from tarp_core import checkpoint_identity as ownership
from tarp_core import determinism
from tarp_core.config import PretrainArgs
from tarp_core.devices import describe_device, resolve_device
from tarp_core.encoders import ENCODER_FILE, atomic_save, load_weights, save_encoder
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


def saved_identity(folder) -> Optional[Dict]:
    """Whose files `folder` holds: None when it is free (absent or empty), else the identity its
    newest training checkpoint (or its encoder checkpoint) carries, {} when they carry none."""
    if ownership.folder_is_free(folder):
        return None
    folder = Path(folder)
    for path in (latest_training_checkpoint(folder), folder / ENCODER_FILE):
        if path is not None and path.is_file():
            state = load_weights(path)
            return dict(state.get(ownership.IDENTITY_KEY) or {})
    return {}


def _save_training_state(folder: Path, objective, optimizer, generator, step: int, config: Dict,
                         metrics: Dict, identity: Dict) -> Path:
    path = atomic_save({"objective": objective.state_dict(), "optimizer": optimizer.state_dict(),
                        "step": step, "generator": generator.get_state(), "torch_rng": torch.get_rng_state(),
                        "method": objective.name, "tasks": list(objective.info.tasks), "config": dict(config),
                        "metrics": dict(metrics), ownership.IDENTITY_KEY: dict(identity)},
                       folder / f"train-{step:08d}.pt")
    for old in folder.iterdir():  # keep only the newest training state
        m = _TRAIN_FILE.match(old.name)
        if m and int(m.group(1)) != step:
            old.unlink(missing_ok=True)
    return path


def _restore_training_state(path: Path, objective, optimizer, generator, identity: Dict):
    """Load a training checkpoint into the objective, optimiser and generator; returns (step, last metrics).

    A checkpoint whose identity is not `identity` (another store's, another run's, another config's)
    is refused with BadInput before anything is loaded."""
    state = load_weights(path)
    ownership.check_identity(state.get(ownership.IDENTITY_KEY), identity, path)
    if state.get("method") != objective.name:
        raise BadInput(f"{path} is a training checkpoint of {state.get('method')}, not {objective.name}; "
                       f"use another checkpoint folder")
    objective.load_state_dict(state["objective"])
    optimizer.load_state_dict(state["optimizer"])
    generator.set_state(state["generator"])
    torch.set_rng_state(state["torch_rng"])
    return int(state["step"]), dict(state.get("metrics", {}))


CHECKPOINT_SECONDS = 600.0  # wall time between checkpoints at the latest (they fall on log steps)
VALIDATION_BATCHES = 8    # batches of held-out steps per validation loss
VALIDATION_SEED = 12345   # the same held-out batches and noise at every validation


@torch.no_grad()
def validation_metrics(objective: Objective, held_out, args: PretrainArgs, device) -> Dict[str, float]:
    """{"val/<metric>": mean}: the objective's loss and metrics on VALIDATION_BATCHES fixed batches of held-out
    steps, drawn and augmented as training draws them, in eval mode (no dual step of a learned KL weight).
    Its random numbers come from a forked, fixed-seeded RNG: training draws the same numbers with or without
    it, so a run with validation trains the weights a run without it would."""
    shift, shift_probability = objective.augmentation
    sums: Dict[str, float] = defaultdict(float)
    forked = [device.index or 0] if device.type == "cuda" else []
    objective.eval()
    try:
        with torch.random.fork_rng(devices=forked):
            torch.manual_seed(VALIDATION_SEED)
            generator = torch.Generator().manual_seed(VALIDATION_SEED)
            for _ in range(VALIDATION_BATCHES):
                batch = held_out.sample(args.batch_size, generator, draw=args.sampling, **objective.sample_kwargs)
                if device.type != "cpu":
                    batch = {k: v.to(device) if torch.is_tensor(v) else v for k, v in batch.items()}
                for key in objective.image_keys:
                    batch[key] = random_shift(batch[key], shift, generator, shift_probability)
                loss, metrics = objective.loss(batch)
                sums["loss"] += float(loss)
                for k, v in metrics.items():
                    sums[k] += v
    finally:
        objective.train()
    return {f"val/{k}": v / VALIDATION_BATCHES for k, v in sums.items()}


def train(objective: Objective, sampler, config: Dict, *, checkpoint_dir, run=None,
          progress: ProgressFn = no_progress, resume: bool = True,
          checkpoint_seconds: float = CHECKPOINT_SECONDS, held_out=None) -> Dict:
    """Train `objective` on batches from `sampler`; returns {"metrics", "checkpoint", "steps", "samples_per_s",
    "determinism", "validation"}.

    With `held_out` (a sampler of episodes training never sees: OfflineData.holdout), `validation_metrics`
    are logged every `validation_every` steps and at the end, and the last ones are the result's
    "validation" ({} without).

    `config` is read through tarp_core.config.PretrainArgs: a key it leaves out (log_every, checkpoint_every,
    seed, threads, device, sampling, ...) takes its declared default. `run` is a store run (or
    None): metrics go to `run.log`, the encoder checkpoint to `run.set_checkpoint` and `run.add_artifact`.
    Checkpoints carry the identity of (run's store, run id, config); with `resume`, a training
    checkpoint in `checkpoint_dir` is continued only when its identity is that one (BadInput
    otherwise), and a store run drops the metric rows it logged after that checkpoint.
    Checkpoints fall every `checkpoint_every` steps and, at a log step, once `checkpoint_seconds`
    have passed since the last (a wall-time bound on what a kill loses; only log steps, so that a
    resumed run averages its metrics over the same windows as an uninterrupted one).
    """
    threads = torch.get_num_threads()
    args = PretrainArgs.of(config)
    torch.set_num_threads(args.threads)
    try:
        # Objectives draw their noise from torch's global RNG: seeded from the run's seed (and saved
        # in training checkpoints), so the same seed gives the same weights; the run records whether
        # torch ran anything without a deterministic implementation.
        with determinism.seeded_torch(args.seed), determinism.watch() as report:
            result = _train(objective, sampler, config, args, run, checkpoint_dir, progress, resume,
                            checkpoint_seconds, held_out)
        determinism.record(run, report)
        return {**result, "determinism": report.describe()}
    finally:
        torch.set_num_threads(threads)


def _train(objective, sampler, config, args, run, checkpoint_dir, progress, resume, checkpoint_seconds,
           held_out) -> Dict:
    """`args`: config.PretrainArgs.of(config) (a key `config` leaves out takes its declared default); the
    identity its checkpoints carry is of `config`."""
    steps, batch_size, log_every, checkpoint_every = args.steps, args.batch_size, args.log_every, args.checkpoint_every
    run_id = getattr(run, "id", None)
    folder = Path(checkpoint_dir)
    folder.mkdir(parents=True, exist_ok=True)
    phase = f"pretrain {objective.name}"
    shift, shift_probability = objective.augmentation
    sample_kwargs = objective.sample_kwargs
    draw = args.sampling

    device = resolve_device(args.device)
    objective.to(device)
    if hasattr(run, "update_config"):  # runtime keys: they enter neither the run's key nor its identity
        run.update_config(describe_device(device))
    generator = torch.Generator().manual_seed(args.seed)  # batches are drawn on the host
    optimizer = torch.optim.Adam([p for p in objective.parameters() if p.requires_grad], lr=args.lr)
    step, logged, validation = 0, {}, {}
    identity = ownership.run_identity(run, config)
    latest = latest_training_checkpoint(folder) if resume else None
    if latest is not None:
        step, logged = _restore_training_state(latest, objective, optimizer, generator, identity)
    if hasattr(run, "truncate_metrics"):  # a resumed run logs the steps after its checkpoint again
        run.truncate_metrics(step)

    objective.train()
    sums: Dict[str, float] = defaultdict(float)
    count = 0
    shown: Dict[str, float] = {}
    start, start_step = time.perf_counter(), step
    window_start = saved_at = start
    progress(phase, step, steps)
    while step < steps:
        batch = sampler.sample(batch_size, generator, draw=draw, **sample_kwargs)
        if device.type != "cpu":  # uint8 frames cross to the device once per batch
            batch = {k: v.to(device, non_blocking=True) if torch.is_tensor(v) else v for k, v in batch.items()}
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
        if held_out is not None and (step % args.validation_every == 0 or step == steps):
            validation = validation_metrics(objective, held_out, args, device)
            if run is not None:
                run.log(step, validation)
        progress(phase, step, steps, **(shown or {"loss": value}),
                 **({"val/loss": validation["val/loss"]} if validation else {}))
        due = checkpoint_every and step % checkpoint_every == 0
        late = step % log_every == 0 and time.perf_counter() - saved_at >= checkpoint_seconds
        if (due or late) and step < steps:
            _save_training_state(folder, objective, optimizer, generator, step, config, logged, identity)
            saved_at = time.perf_counter()

    _save_training_state(folder, objective, optimizer, generator, step, config, logged, identity)
    encoder_path = save_encoder(folder / ENCODER_FILE, objective.encoder, objective.name, run_id,
                                {**objective.checkpoint_extras(), ownership.IDENTITY_KEY: identity})
    if run is not None:
        run.set_checkpoint(encoder_path)
        run.add_artifact("checkpoint", encoder_path)
    elapsed = time.perf_counter() - start
    if held_out is not None and not validation:  # a run resumed at its last step
        validation = validation_metrics(objective, held_out, args, device)
    return {"metrics": logged, "validation": validation, "checkpoint": str(encoder_path), "steps": step,
            "samples_per_s": (step - start_step) * batch_size / elapsed if step > start_step and elapsed > 0 else None}
