"""Who wrote a checkpoint, so that only the run that wrote it continues it.

Run ids start at 1 in every store, so a checkpoint folder named after a run id (or after the
command's arguments) can hold the files of a run of another store, of a finished run, or of a
run with another config. Every resumable run kind writes

    identity(store, run_id, config) -> {"store": <Store.uid>, "run_id": <id>, "config_hash": <hash>}

into each checkpoint it saves (under IDENTITY_KEY), and before it continues one it either

- `check_identity(saved, expected, path)`: refuses, in one line (BadInput), a checkpoint whose
  identity is not exactly the expected one; or, before a run is opened,
- `owner_to_resume(store, saved, config, path, kind)`: None when nothing was saved, the id of the
  run of this store that wrote it when that run is unfinished (failed, interrupted or abandoned:
  its heartbeat stopped) and has this config, so the caller reopens that run (`Store.resume_run`); anything else
  is refused in one line naming the folder.

`config_hash` ignores the keys that do not change what a run computes (IGNORED_KEYS: torch threads
and the like), so a run resumed with another thread count is still the same run. This module
imports neither torch nor the store.
"""

import hashlib
import json
from pathlib import Path
from typing import Iterable, Mapping, Optional

from tarp_core.devices import RUNTIME_KEYS
from tarp_core.errors import BadInput

IDENTITY_KEY = "identity"
IGNORED_KEYS = RUNTIME_KEYS
UNFINISHED = ("failed", "interrupted", "abandoned")  # the store's resumable statuses


def config_hash(config: Mapping, ignore: Iterable[str] = IGNORED_KEYS) -> str:
    """A short stable hash of a run's config (JSON, keys sorted), without the `ignore` keys."""
    ignored = set(ignore)
    kept = {str(k): v for k, v in dict(config or {}).items() if str(k) not in ignored}
    text = json.dumps(kept, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def store_uid(store) -> Optional[str]:
    """The store's stable unique id (`Store.uid`), or None without a store."""
    if store is None:
        return None
    uid = getattr(store, "uid", None)
    return None if uid is None else str(uid)


def identity(store, run_id, config: Mapping) -> dict:
    """The identity a run writes into its checkpoints: its store's uid, its run id, its config's hash."""
    return {"store": store_uid(store), "run_id": None if run_id is None else int(run_id),
            "config_hash": config_hash(config)}


def run_identity(run, config: Mapping) -> dict:
    """The identity the checkpoints of `run` carry: an open store run (tarp_core.store.ActiveRun) knows its
    store and id; a run of None (training without a store) has neither. The learners hand their run here
    and never touch its store."""
    return identity(getattr(run, "store", None), getattr(run, "id", None), config)


def _describe(ident: Mapping) -> str:
    store, run_id = ident.get("store"), ident.get("run_id")
    where = f"store {str(store)[:8]}" if store else "no store"
    return f"run {run_id} of {where}" if run_id is not None else f"an unrecorded run of {where}"


def check_identity(saved: Optional[Mapping], expected: Mapping, path) -> None:
    """Raise BadInput (one line naming `path`) unless the saved identity is exactly `expected`."""
    if not saved:
        raise BadInput(f"{path} carries no run identity (written by another run or an older tarp); "
                       f"move it aside or use another folder")
    if saved.get("store") != expected.get("store") or saved.get("run_id") != expected.get("run_id"):
        raise BadInput(f"{path} belongs to {_describe(saved)}, not {_describe(expected)}; "
                       f"move it aside or use another folder")
    if saved.get("config_hash") != expected.get("config_hash"):
        raise BadInput(f"{path} belongs to {_describe(saved)} with another config; "
                       f"run it with the same settings, or use another folder")


def owner_to_resume(store, saved: Optional[Mapping], config: Mapping, path, kind: str) -> Optional[int]:
    """Before opening a run: which run of `store` may continue the checkpoint at `path`.

    None when nothing is saved there (`saved` is None); the saved run's id when it is a `kind`
    run of this store that did not complete and whose config hashes like `config`. Everything
    else (another store's file, an identity-less file, a completed or live run, another config)
    raises BadInput in one line naming `path`.
    """
    if saved is None:
        return None
    uid = store_uid(store)
    if not saved or saved.get("store") is None or saved.get("store") != uid:
        owner = _describe(saved) if saved else "another run (no identity)"
        raise BadInput(f"{path} holds the files of {owner}, not of this store ({str(uid)[:8]}); "
                       f"move it aside or use another folder")
    run_id = saved.get("run_id")
    try:
        run = store.get_run(int(run_id))
    except (BadInput, TypeError, ValueError):
        raise BadInput(f"{path} holds the files of run {run_id}, which this store does not have; "
                       f"move it aside or use another folder") from None
    if run.kind != kind:
        raise BadInput(f"{path} holds the files of {run.kind} run {run.id}, which {kind} runs cannot continue; "
                       f"use another folder")
    if saved.get("config_hash") != config_hash(config):
        raise BadInput(f"{path} holds the files of {kind} run {run.id} with another config; run it with the "
                       f"same settings to continue it, or use another folder")
    if run.status == "completed":
        raise BadInput(f"{path} holds the files of {kind} run {run.id}, which completed; use another folder")
    if run.status == "running":
        raise BadInput(f"{path} belongs to {kind} run {run.id}, which is running now; use another folder")
    if run.status not in UNFINISHED:
        raise BadInput(f"{path} holds the files of {kind} run {run.id} ({run.status}); use another folder")
    return int(run.id)


def folder_is_free(folder) -> bool:
    """True when `folder` does not exist or is empty: a new run may start in it."""
    folder = Path(folder)
    return not folder.exists() or (folder.is_dir() and not any(folder.iterdir()))
