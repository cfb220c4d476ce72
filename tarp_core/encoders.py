"""Encoder checkpoints: the one writer and the one loader every downstream user goes through.

A checkpoint is a torch file holding
    {"encoder": state_dict, "spec": {architecture, image_size, channels, frame_stack, latent},
     "method": str, "run_id": int | None}
and whatever the objective adds (`Objective.checkpoint_extras`, e.g. policy-bc's "policy").
`load_encoder` takes a checkpoint path or a pretrain run id (resolved through the store),
rebuilds the encoder from its spec and refuses, in one line, an encoder whose spec does
not match the environment it is about to be used with.
"""

import os
from pathlib import Path
from typing import Dict, Optional, Tuple, Union

import torch

from tarp_core.errors import BadInput
from tarp_core.nets.encoder import ConvEncoder

ENCODER_FILE = "encoder.pt"
CHECKED_KEYS = ("image_size", "channels", "frame_stack")


def default_checkpoint_dir(run_id, root) -> Path:
    """Where a pretrain run keeps its checkpoints unless told otherwise: <root>/pretrain-<id>/."""
    return Path(root) / f"pretrain-{run_id}"


def atomic_save(obj, path, save=torch.save) -> Path:
    """torch.save (or `save`, e.g. torch.jit.save) to a temporary name, fsync, then rename and fsync the
    folder, so a crash or a full disk never leaves half a file: the file before it stays, and no `.tmp` is
    left behind. A full disk is a DiskFull (tarp_core.diskspace), one line."""
    import io

    from tarp_core.diskspace import DiskFull, ensure_space, free_bytes

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    buffer = io.BytesIO()
    save(obj, buffer)  # in memory first: its size is known before a byte reaches the disk
    data = buffer.getbuffer()
    ensure_space(tmp, len(data))
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        _fsync_folder(path.parent)
    except BaseException as err:
        tmp.unlink(missing_ok=True)
        if isinstance(err, OSError) and err.errno == 28:  # ENOSPC after all (another writer took the room)
            raise DiskFull(path, len(data), free_bytes(path)) from None
        raise
    return path


def _fsync_folder(folder: Path) -> None:
    """Make a rename in `folder` durable (a no-op where folders cannot be opened, e.g. Windows)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _numpy_globals() -> list:
    """The numpy types a checkpoint of tarp's holds (replay bookkeeping, episode actions): arrays are
    rebuilt from their dtype and bytes, nothing else is constructed."""
    import numpy as np

    dtypes = [type(np.dtype(t)) for t in ("float32", "float64", "int32", "int64", "uint8", "bool")]
    core = getattr(np, "_core", None) or np.core  # numpy 2 renamed it
    return [core.multiarray._reconstruct, np.ndarray, np.dtype, *dtypes]


def load_weights(path):
    """torch.load of a file tarp wrote, weights only: tensors, numbers, strings, containers and numpy
    arrays; any other object in the file (a pickled class or function: code) is refused by torch
    before it is built. Raises what torch raises; callers turn it into their one-line message."""
    # TorchVersion: a str subclass that configs recording torch.__version__ carry (PPO agents' files).
    with torch.serialization.safe_globals([*_numpy_globals(), torch.torch_version.TorchVersion]):
        return torch.load(path, map_location="cpu", weights_only=True)


def save_encoder(path, encoder: ConvEncoder, method: str, run_id: Optional[int] = None,
                 extras: Optional[Dict] = None) -> Path:
    """Write an encoder checkpoint (see the module docstring) plus `extras` entries; returns its path."""
    state = {k: v.detach().cpu().clone() for k, v in encoder.state_dict().items()}
    return atomic_save({**(extras or {}), "encoder": state, "spec": dict(encoder.spec), "method": method,
                        "run_id": None if run_id is None else int(run_id)}, path)


def _resolve(source, store) -> Tuple[Path, str]:
    """(checkpoint path, how to name it in messages) for a path or a run id."""
    if isinstance(source, int) or (isinstance(source, str) and source.isdigit() and not os.path.exists(source)):
        run_id = int(source)
        if store is None:
            raise BadInput(f"encoder {run_id} looks like a run id, but no experiment store was given to look it up")
        run = store.get_run(run_id)  # BadInput when there is no such run
        if not run.checkpoint_path:
            raise BadInput(f"run {run_id} ({run.kind} {run.method or ''}, {run.status}) has no encoder checkpoint"
                           + ("; pretrain runs record one when they complete" if run.kind == "pretrain" else ""))
        if not os.path.isfile(run.checkpoint_path):
            return _made_again(run, store)
        return Path(run.checkpoint_path), f"run {run_id}"
    path = Path(source)
    if path.is_dir() and (path / ENCODER_FILE).exists():
        path = path / ENCODER_FILE
    return path, str(path)


def _made_again(run, store) -> Tuple[Path, str]:
    """The encoder of a run whose file is gone from this machine: that of the newest completed run with
    the same key (the same pretraining made again, as a recipe does), else the missing path (the loader
    names it)."""
    again = store.find_by_key(run.key, ("completed",)) if run.key else None
    if again is not None and again.checkpoint_path and os.path.isfile(again.checkpoint_path):
        return Path(again.checkpoint_path), f"run {again.id} (run {run.id} made again)"
    return Path(run.checkpoint_path), f"run {run.id}"


def _describe(spec: Dict, with_channels: bool) -> str:
    size = spec["image_size"]
    text = f"{size}x{size} images with {spec['frame_stack']}"
    return text + (f" stacked {spec['channels']}-channel frames" if with_channels else " stacked frames")


def check_spec(spec: Dict, expect: Dict, who: str, env: Optional[str] = None) -> None:
    """BadInput when the encoder's spec differs from the expected image size, channels or frame stack."""
    keys = [k for k in CHECKED_KEYS if k in expect]
    if all(spec.get(k) == expect[k] for k in keys):
        return
    with_channels = "channels" in keys and spec.get("channels") != expect["channels"]
    full = {k: expect.get(k, spec.get(k)) for k in CHECKED_KEYS}
    gives = _describe(full, with_channels).replace(" stacked frames", "").replace(" stacked ", " ")
    where = f"env {env}" if env else "the environment"
    raise BadInput(f"encoder of {who} expects {_describe(spec, with_channels)}, but {where} gives {gives}")


def load_checkpoint(source: Union[str, int, Path], store=None) -> Tuple[Dict, str]:
    """Read an encoder checkpoint dict (no spec check); returns (checkpoint, name for messages)."""
    path, who = _resolve(source, store)
    if not path.exists():
        raise BadInput(f"encoder checkpoint not found: {path}" + (f" (recorded by {who})" if who != str(path) else ""))
    if path.is_dir():
        raise BadInput(f"{path} is a folder without {ENCODER_FILE}; give an encoder checkpoint file or a run id")
    try:
        ckpt = load_weights(path)
    except Exception as err:  # noqa: BLE001 - any unreadable file is the user's bad input
        raise BadInput(f"{path} is not an encoder checkpoint ({type(err).__name__})") from None
    if not isinstance(ckpt, dict) or "encoder" not in ckpt or "spec" not in ckpt:
        hint = ""
        if isinstance(ckpt, dict) and "objective" in ckpt:
            hint = f"; it is a training checkpoint, the encoder is {path.parent / ENCODER_FILE}"
        raise BadInput(f"{path} is not an encoder checkpoint (no 'encoder' and 'spec' entries){hint}")
    if who == str(path) and ckpt.get("run_id") is not None:
        who = f"run {ckpt['run_id']}"
    return ckpt, who


def load_encoder(source: Union[str, int, Path], store=None, expect: Optional[Dict] = None,
                 env: Optional[str] = None) -> Tuple[ConvEncoder, Dict]:
    """The encoder of a checkpoint file or pretrain run id, checked against `expect`.

    `expect` names what the environment gives, e.g. {"image_size": 64, "channels": 3,
    "frame_stack": 3} (the default); `env` names the environment in the mismatch message.
    Returns (encoder in eval mode on the CPU, checkpoint dict).
    """
    ckpt, who = load_checkpoint(source, store)
    spec = ckpt["spec"]
    expect = {"image_size": 64, "channels": 3, "frame_stack": 3} if expect is None else expect
    missing = [k for k in CHECKED_KEYS + ("latent", "architecture") if k not in spec]
    if missing:
        raise BadInput(f"encoder checkpoint of {who} has an incomplete spec (missing {', '.join(missing)})")
    check_spec(spec, expect, who, env)
    try:
        encoder = ConvEncoder.from_spec(spec)
        encoder.load_state_dict(ckpt["encoder"])
    except (ValueError, RuntimeError) as err:
        raise BadInput(f"encoder checkpoint of {who} does not fit its spec: {str(err).splitlines()[0]}") from None
    return encoder.eval(), ckpt
