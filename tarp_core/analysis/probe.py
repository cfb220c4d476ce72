"""Probing networks on a frozen encoder's features (paper section 5, figure 7a-b).

Episodes are split (seeded) into train and held-out ones, so no held-out frame shares an episode,
and hence a background video, with a training frame. Every frame of those episodes is encoded
once, under no_grad; features are standardised with the training frames' mean and std. Then an
MLP (2 x 256 by default) is trained on them with Adam:

- `state`: regresses infos/state, each dimension standardised with the training frames' mean and
  std, so the held-out MSE is normalised per dimension (1.0 = predicting the training mean).
  Logged: probe/state_mse (mean over dimensions) and probe/state_mse/<i>.
- `background`: classifies infos/background_id. Logged: probe/background_accuracy on the held-out
  frames, probe/background_chance, the frequency of the held-out split's most common class, and
  probe/background_seen, the fraction of held-out frames whose background some training episode
  shows (a background never seen in training cannot be classified: the accuracy's ceiling).

Each probe is a store run of kind "probe": method = the encoder's, parent = its pretrain run; the run
layer (tarp_core.runs.probe) opens it and passes it in.
"""

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Dict, Mapping, Optional, Sequence

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from tarp_core import determinism
from tarp_core.analysis.inputs import AnalysisInput, encode_frames, episode_frames, split_episodes
from tarp_core.devices import resolve_device
from tarp_core.errors import BadInput, unknown
from tarp_core.hyperparameters import Args, Hyperparameter, apply_overrides, count, declare, defaults, rate, whole
from tarp_core.nets.mlp import mlp
from tarp_core.progress import ProgressFn, no_progress

TARGETS = ("state", "background")
@dataclass(frozen=True)
class ProbeArgs(Args):
    """A probe's hyperparameters: an MLP from frozen features to the target."""

    steps: int = declare(count(2000))
    batch_size: int = declare(count(256))
    lr: float = declare(rate(1e-3))
    hidden: int = declare(count(256))
    layers: int = declare(whole(2, "hidden layers (0: a linear probe)"))
    held_out: float = declare(Hyperparameter(0.2, float, low=0, high=1, low_open=True, high_open=True,
                                             help="fraction of episodes held out"))
    log_every: int = declare(count(100))
    seed: int = declare(whole(0))


PROBE = ProbeArgs.table()
PROBE_DEFAULTS = defaults(PROBE)
EVAL_BATCH = 4096
STATE_KEY = "probe/state_mse"
ACCURACY_KEY = "probe/background_accuracy"
CHANCE_KEY = "probe/background_chance"
HEADLINE = {"state": STATE_KEY, "background": ACCURACY_KEY}


def probe_config(target: str, overrides: Optional[Mapping] = None) -> Dict:
    """The probe's hyperparameters with `overrides` applied; BadInput for an unknown target or key."""
    if target not in TARGETS:
        raise unknown("probe target", target, TARGETS)
    config = apply_overrides(PROBE_DEFAULTS, overrides or {}, PROBE)
    return {"target": target, **config}


def _standardise(train: torch.Tensor, *others: torch.Tensor):
    """Scale by the training rows' mean and std (a dimension without spread keeps std 1)."""
    mean, std = train.mean(0), train.std(0, unbiased=False)
    std = torch.where(std > 1e-6, std, torch.ones_like(std))
    return [(x - mean) / std for x in (train, *others)]


@torch.no_grad()
def _predict(net: nn.Module, x: torch.Tensor) -> torch.Tensor:
    return torch.cat([net(x[i:i + EVAL_BATCH]) for i in range(0, len(x), EVAL_BATCH)]) if len(x) else x


def train_probe(train_x: torch.Tensor, train_y: torch.Tensor, test_x: torch.Tensor, test_y: torch.Tensor,
                target: str, config: Mapping, log: Optional[Callable[[int, Dict], None]] = None,
                progress: ProgressFn = no_progress, device="cpu") -> Dict[str, float]:
    """Train a probe on (features, targets) and return its final held-out metrics.

    state: `train_y`/`test_y` are float (N, S) raw states; background: int64 (N,) class indices.
    `log(step, metrics)` receives the training loss and held-out metric every log_every steps (and
    at the last step); the returned metrics add the per-dimension MSEs, the metric on the training
    frames (<key>_train) and, for background, the chance level.
    """
    args = ProbeArgs.of(config)
    steps, batch_size, log_every = args.steps, args.batch_size, args.log_every
    train_x, test_x, train_y, test_y = (t.to(device) for t in (train_x, test_x, train_y, test_y))
    train_x, test_x = _standardise(train_x.float(), test_x.float())
    if target == "state":
        train_y, test_y = _standardise(train_y.float(), test_y.float())
        out_dim = train_y.shape[1]
    else:
        out_dim = int(max(train_y.max(), test_y.max())) + 1
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(args.seed)
        net = mlp(train_x.shape[1], args.hidden, out_dim, layers=args.layers).to(device)
    generator = torch.Generator().manual_seed(args.seed)
    optimizer = torch.optim.Adam(net.parameters(), lr=args.lr)

    def loss_of(pred, y):
        return F.mse_loss(pred, y) if target == "state" else F.cross_entropy(pred, y)

    def evaluate(x, y) -> Dict[str, float]:
        pred = _predict(net, x)
        if target == "state":
            per_dim = ((pred - y) ** 2).mean(0)
            return {STATE_KEY: float(per_dim.mean()), **{f"{STATE_KEY}/{i}": float(v) for i, v in enumerate(per_dim)}}
        return {ACCURACY_KEY: float((pred.argmax(1) == y).float().mean())}

    phase, headline = f"probe {target}", HEADLINE[target]
    window, count, metrics = 0.0, 0, {}
    for step in range(1, steps + 1):
        idx = torch.randint(len(train_x), (batch_size,), generator=generator).to(device)  # drawn on the host
        loss = loss_of(net(train_x[idx]), train_y[idx])
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        window, count = window + float(loss.detach()), count + 1
        if step % log_every == 0 or step == steps:
            metrics = evaluate(test_x, test_y)
            logged = {"probe/train_loss": window / count, headline: metrics[headline]}
            if log is not None:
                log(step, logged)
            window, count = 0.0, 0
            progress(phase, step, steps, **{headline.split("/")[-1]: metrics[headline]})
    metrics[f"{headline}_train"] = evaluate(train_x, train_y)[headline]  # the fit, to tell over- from underfitting
    if target == "background":
        metrics[CHANCE_KEY] = float(torch.bincount(test_y.cpu()).max()) / len(test_y)
    return metrics


@dataclass
class ProbeSplit:
    """The episodes a probe trains and is scored on, and (background) the class ids they show."""

    train: np.ndarray                   # episode indices, sorted
    held_out: np.ndarray
    classes: Optional[np.ndarray] = None  # the background ids, sorted (target background)


def probe_split(inp: AnalysisInput, target: str, config: Mapping) -> ProbeSplit:
    """The seeded train / held-out split of `inp`'s episodes; BadInput (before any run starts) for data
    of one background (target background) or of fewer than two episodes."""
    loaded = inp.data
    ids = None
    if target == "background":
        ids = np.unique(loaded.background_ids)
        if len(ids) < 2:
            raise BadInput(f"the datasets show one background (id {ids[0]}): the background probe needs data "
                           "collected with distractors (e.g. tarp collect --distractors images)")
    args = ProbeArgs.of(config)
    train_eps, test_eps = split_episodes(loaded.info.episodes, args.held_out, args.seed)
    return ProbeSplit(train_eps, test_eps, ids)


def probe_run_config(inp: AnalysisInput, config: Mapping) -> Dict:
    """The config a probe run records: the probe's hyperparameters, the encoder and the datasets."""
    return {**config, "encoder": inp.source, **inp.identity, "encoder_checkpoint": inp.checkpoint,
            "datasets": resolved(inp.files)}


def probe(inp: AnalysisInput, target: str, config: Mapping, run=None, split: Optional[ProbeSplit] = None, *,
          threads: int = 1, progress: ProgressFn = no_progress, device: str = "cpu") -> Dict[str, float]:
    """Train one probe on the frozen encoder of `inp` (load_analysis_input) and return its final metrics.

    `config` is probe_config's; `split` probe_split's (made here when None). Every frame of the split's
    episodes is encoded once; the training loss and held-out metric go to `run.log` (an open store
    run, or None), and the final metrics are logged at the last step, where `probe_summary` reads
    them back; `run` is tagged with what determinism.watch found. The run layer
    (tarp_core.runs.probe) opens the run and records the datasets it uses.
    """
    loaded = inp.data
    split = probe_split(inp, target, config) if split is None else split
    torch_device = resolve_device(device)
    inp.encoder.to(torch_device)
    previous = torch.get_num_threads()
    torch.set_num_threads(int(threads))
    try:
        with determinism.watch() as report:
            features = {}
            for name, episodes in (("train", split.train), ("held-out", split.held_out)):
                frame, first = episode_frames(loaded, episodes)
                x = encode_frames(inp.encoder, loaded, frame, first, progress=progress, phase=f"encode {name}",
                                  device=torch_device)
                if target == "state":
                    y = torch.from_numpy(loaded.states[frame.numpy()])
                else:  # background ids -> class indices 0..K-1 (ids may be -1 or sparse)
                    y = torch.from_numpy(np.searchsorted(split.classes,
                                                         loaded.background_ids[frame.numpy()]).astype(np.int64))
                features[name] = (x, y)
            metrics = train_probe(*features["train"], *features["held-out"], target, config,
                                  log=None if run is None else run.log, progress=progress, device=torch_device)
            metrics.update({"probe/train_frames": len(features["train"][0]),
                            "probe/held_out_frames": len(features["held-out"][0]),
                            "probe/train_episodes": len(split.train), "probe/held_out_episodes": len(split.held_out)})
            if target == "background":
                metrics["probe/background_classes"] = len(split.classes)
                # A background no training episode shows cannot be classified: the accuracy's ceiling.
                seen = torch.isin(features["held-out"][1], features["train"][1])  # host tensors
                metrics["probe/background_seen"] = float(seen.float().mean())
            # The headline was logged at the last step already; the rest joins it there.
            if run is not None:
                run.log(ProbeArgs.of(config).steps, {k: v for k, v in metrics.items() if k != HEADLINE[target]})
        determinism.record(run, report)
    finally:
        torch.set_num_threads(previous)
    return metrics


def resolved(files: Sequence[str]) -> list:
    """Absolute paths of dataset files, as runs record them (so a later lookup matches from any folder)."""
    from tarp_core.data.offline import find_datasets

    return [str(Path(f).resolve()) for f in find_datasets(files)]


def probe_summary(store, run_id: int) -> Dict:
    """What a probe run found: {"run_id", "target", "method", "encoder", "parent_run", "suite", "seed",
    "datasets", "metrics" (final values), "train_episodes", "held_out_episodes", "train_frames",
    "held_out_frames"}."""
    run = store.get_run(run_id)
    metrics = {k: m.value for k, m in store.last_metrics(run_id).items() if k != "probe/train_loss"}
    counts = {name: int(metrics.pop(f"probe/{name}")) for name in
              ("train_episodes", "held_out_episodes", "train_frames", "held_out_frames") if f"probe/{name}" in metrics}
    return {"run_id": run.id, "target": run.config.get("target"), "method": run.method,
            "encoder": run.config.get("encoder"), "parent_run": run.parent_id, "suite": run.suite, "seed": run.seed,
            "datasets": run.config.get("datasets", []), "metrics": metrics, **counts}
