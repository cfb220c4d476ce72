"""The encoder under analysis, the episodes it is analysed on, and its features of them.

An encoder is a pretrain run id or an encoder checkpoint path (through tarp_core.encoders, the
one loader), an encoder from outside tarp (a TorchScript file or a plug-in: tarp_core.external_encoders;
its data are always named), or `scratch`: a randomly initialised encoder (seeded), the paper's lower reference.
Its data are explicit dataset files or folders, or by default the datasets its pretrain run
read (the store's run_datasets). Frames stay uint8 in one array (tarp_core.data.offline) and are
stacked by index per batch, exactly as pretraining and the env stack them.

Nothing here reads the env registry: what a suite decides (a scratch encoder's default datasets and
frame stack) is resolved by the run layer (tarp_core.runs.probe) and passed in.
"""

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch

from tarp_core.data.offline import OfflineData
from tarp_core.errors import BadInput
from tarp_core.nets.encoder import ConvEncoder
from tarp_core.progress import ProgressFn, no_progress

SCRATCH = "scratch"
ENCODE_BATCH = 256


@dataclass
class AnalysisInput:
    """An encoder (eval mode, CPU) and the data it is analysed on."""

    encoder: torch.nn.Module        # a ConvEncoder, or an ExternalEncoder
    method: str                    # the encoder's method ("scratch" for a random encoder)
    source: str                    # the encoder as the user named it
    parent_run: Optional[int]      # the pretrain run it came from, when this store holds it
    checkpoint: Optional[str]      # absolute path of its checkpoint (None for scratch)
    files: List[str]
    data: OfflineData
    identity: Dict = field(default_factory=dict)  # an external encoder's (external_encoders.identity)

    @property
    def suite(self) -> str:
        return self.data.info.suite


def _checkpoint_path(source, store, parent: Optional[int]) -> Optional[str]:
    if os.path.exists(str(source)):
        path = Path(source)
        return str((path / "encoder.pt" if path.is_dir() else path).resolve())
    if parent is not None:
        return store.get_run(parent).checkpoint_path
    return None


def _pretrain_datasets(store, parent: Optional[int], who: str) -> List[str]:
    """The dataset files the encoder's pretrain run read, as recorded in the store."""
    records = store.run_datasets(parent) if parent is not None and store is not None else []
    if not records:
        where = f"pretrain run {parent} records no datasets" if parent is not None else \
            f"encoder of {who} has no pretrain run in this store to take its datasets from"
        raise BadInput(f"{where}; name the dataset files with --data")
    missing = [r.path for r in records if not os.path.exists(r.path)]
    if missing:
        raise BadInput(f"the datasets of pretrain run {parent} are gone: {', '.join(missing)}; "
                       "name the dataset files with --data")
    return [r.path for r in records]


def analysis_files(store, encoder, data: Optional[Sequence[str]] = None,
                   scratch_files: Optional[Callable[[], Sequence[str]]] = None):
    """(dataset files, encoder checkpoint or None, who, its pretrain run in this store or None) of an
    analysis: `data` expanded, else the encoder's pretraining datasets, else (scratch) `scratch_files()`
    (the run layer's: the suite's default datasets under <workspace>/datasets/)."""
    from tarp_core.data.offline import find_datasets
    from tarp_core.encoders import load_checkpoint
    from tarp_core.external_encoders import is_external, label

    source = str(encoder)
    if is_external(source):
        if not data:
            raise BadInput(f"encoder {label(source)} comes from outside tarp, with no pretraining data in the store: "
                           "name the dataset files to analyse it on with --data")
        files, ckpt, who, parent = find_datasets(data), None, label(source), None
    elif source == SCRATCH:
        if not data and scratch_files is None:
            raise BadInput("a scratch encoder has no pretraining data: name the dataset files")
        files = find_datasets(data) if data else scratch_files()
        ckpt, who, parent = None, SCRATCH, None
    else:
        ckpt, who = load_checkpoint(source, store)
        parent = ckpt.get("run_id")
        written_by = (ckpt.get("identity") or {}).get("store")  # the uid of the store whose run wrote it
        if parent is not None and (store is None or not store.list_runs(ids=[parent])
                                   or (written_by is not None and written_by != store.uid)):
            parent = None  # a checkpoint from another store: its run id means nothing here
        files = find_datasets(data) if data else _pretrain_datasets(store, parent, who)
    if not files:
        raise BadInput("no dataset files given")
    return [str(f) for f in files], ckpt, who, parent


def load_analysis_input(store, encoder, data: Optional[Sequence[str]] = None, seed: int = 0,
                        progress: ProgressFn = no_progress, default_frame_stack: Optional[int] = None) -> AnalysisInput:
    """Resolve `encoder` (run id, checkpoint path or "scratch") and load the data to analyse it on.

    A checkpoint's frame stack is its own; a scratch encoder's is the one the files record, else
    `default_frame_stack` (the run layer passes the files' suite's). BadInput for a missing encoder or
    dataset, an encoder whose image size, channels or frame stack do not fit the datasets, or an
    encoder without recorded datasets when `data` is None.
    """
    from tarp_core.data.offline import dataset_attrs, recorded_frame_stack
    from tarp_core.encoders import load_encoder
    from tarp_core.external_encoders import is_external

    source = str(encoder)
    files, ckpt, who, parent = analysis_files(store, encoder, data)
    if is_external(source):
        return _external_input(source, files, progress)
    if ckpt is None:
        attrs = dataset_attrs(files)
        if default_frame_stack is None and any("frame_stack" not in a for a in attrs.values()):
            raise TypeError("a scratch encoder on files that record no frame stack needs default_frame_stack "
                            "(the run layer passes the suite's)")
        frame_stack = recorded_frame_stack(attrs, default_frame_stack)
    else:
        frame_stack = int(ckpt["spec"]["frame_stack"])
    loaded = OfflineData.load(files, frame_stack=frame_stack, progress=progress)
    info = loaded.info
    if ckpt is None:
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(seed))
            net = ConvEncoder(image_size=info.image_size, in_channels=info.channels * frame_stack,
                              frame_stack=frame_stack).eval()
        method = SCRATCH
    else:
        expect = {"image_size": info.image_size, "channels": info.channels, "frame_stack": frame_stack}
        try:
            net, ckpt = load_encoder(source, store=store, expect=expect)
        except BadInput as err:  # name what does not fit: the datasets, not an environment
            raise BadInput(str(err).replace("the environment gives", "the datasets hold")) from None
        method = ckpt.get("method") or "pretrained"
    net.requires_grad_(False)
    return AnalysisInput(net, method, source, parent, _checkpoint_path(source, store, parent)
                         if ckpt is not None else None, [str(f) for f in files], loaded)


def _external_input(source: str, files: List[str], progress: ProgressFn) -> AnalysisInput:
    """An external encoder on the named files, checked against the frames they hold."""
    from tarp_core.encoders import check_spec
    from tarp_core.external_encoders import file_path, identity, label, load_external

    net = load_external(source)
    loaded = OfflineData.load(files, frame_stack=net.frame_stack, progress=progress)
    info = loaded.info
    expect = {"image_size": info.image_size, "channels": info.channels, "frame_stack": net.frame_stack}
    try:
        check_spec(net.spec, expect, label(source))
    except BadInput as err:
        raise BadInput(str(err).replace("the environment gives", "the datasets hold")) from None
    path = file_path(source)
    net.requires_grad_(False)
    return AnalysisInput(net, label(source), source, None, str(path.resolve()) if path is not None else None,
                         [str(f) for f in files], loaded, identity(source))


def split_episodes(num_episodes: int, held_out: float = 0.2, seed: int = 0) -> Tuple[np.ndarray, np.ndarray]:
    """(train, held-out) episode indices, sorted; a seeded permutation, at least one episode each."""
    if not 0.0 < held_out < 1.0:
        raise BadInput(f"held_out must lie strictly between 0 and 1, got {held_out}")
    if num_episodes < 2:
        raise BadInput(f"probing splits episodes into train and held-out ones; the datasets hold "
                       f"{num_episodes} episode")
    order = np.random.default_rng(int(seed)).permutation(num_episodes)
    n_test = min(num_episodes - 1, max(1, int(round(held_out * num_episodes))))
    return np.sort(order[n_test:]), np.sort(order[:n_test])


def episode_frames(data: OfflineData, episodes: Sequence[int]) -> Tuple[torch.Tensor, torch.Tensor]:
    """Global indices of every frame of these episodes, and of each frame's episode start."""
    bounds = data.episode_frames[np.asarray(episodes, np.int64)]
    frame = np.concatenate([np.arange(a, b + 1) for a, b in bounds]) if len(bounds) else np.zeros(0, np.int64)
    first = np.concatenate([np.full(b - a + 1, a) for a, b in bounds]) if len(bounds) else np.zeros(0, np.int64)
    return torch.from_numpy(frame.astype(np.int64)), torch.from_numpy(first.astype(np.int64))


def frame_starts(data: OfflineData, frame: np.ndarray) -> np.ndarray:
    """The first global frame index of the episode that holds each frame."""
    starts = data.episode_frames[:, 0]
    return starts[np.searchsorted(starts, np.asarray(frame), side="right") - 1]


@torch.no_grad()
def encode_frames(encoder: ConvEncoder, data: OfflineData, frame: torch.Tensor, first: torch.Tensor,
                  batch_size: int = ENCODE_BATCH, progress: ProgressFn = no_progress,
                  phase: str = "encode frames", device="cpu") -> torch.Tensor:
    """Features (N, latent) float32 (on the host) of the frame stacks ending at `frame`; uint8 until each
    batch, which crosses to the encoder's `device` once."""
    encoder.eval()
    out = torch.empty(len(frame), encoder.latent)
    for start in range(0, len(frame), batch_size):
        stop = min(start + batch_size, len(frame))
        out[start:stop] = encoder(data.stack(frame[start:stop], first[start:stop]).to(device)).cpu()
        progress(phase, stop, len(frame))
    return out
