"""What every run spec shares: serialisation, the workspace its files land under, its key, its outcome.

A spec is a frozen dataclass naming what to run (`to_dict()` / `from_dict()` round-trip it through
JSON types). Its `workspace` is an absolute folder (default: the working directory when the spec is
made, recorded in the spec): every file a run makes or finds by default is under it (datasets/,
checkpoints/, reports/saliency/); nothing depends on the working directory of the process that runs it. Its key is `tarp_core.store.keys.run_key` of its resolved config,
the identities of its input data and its seed: the key the store gives the run it makes.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Dict, Iterable, List, Optional, Sequence

from tarp_core.errors import BadInput

from tarp_core.store.keys import run_key


def distinct_ids(values: Iterable, what: str = "seeds") -> List[int]:
    """`values` as ints, refused (BadInput, naming `what`) when empty or when one repeats: the one check of
    a transfer's seeds (and of run ids to resume), from the CLI to the learner."""
    values = [int(v) for v in values]
    if not values:
        raise BadInput(f"{what}: none given")
    repeated = sorted({v for v in values if values.count(v) > 1})
    if repeated:
        raise BadInput(f"{what} names {', '.join(map(str, repeated))} more than once: {','.join(map(str, values))}")
    return values


def default_workspace() -> str:
    return os.getcwd()


class SpecBase:
    """Mixin of the spec dataclasses: `kind` (class attribute), the workspace, to_dict/from_dict."""

    kind = ""
    TUPLE_FIELDS: Sequence[str] = ()  # list-valued fields, held as tuples (the spec is frozen)

    def __post_init__(self):
        object.__setattr__(self, "workspace", str(Path(self.workspace).expanduser().resolve()))
        for name in self.TUPLE_FIELDS:
            value = getattr(self, name)
            object.__setattr__(self, name, tuple(value) if value is not None else ())
        if hasattr(self, "overrides"):
            object.__setattr__(self, "overrides", dict(self.overrides or {}))

    def to_dict(self) -> Dict[str, Any]:
        """JSON types only (tuples as lists), with the spec's kind."""
        out = {"kind": self.kind}
        for name, value in asdict(self).items():
            out[name] = list(value) if isinstance(value, tuple) else value
        return out

    @classmethod
    def from_dict(cls, values: Dict[str, Any]):
        if values.get("kind", cls.kind) != cls.kind:
            raise ValueError(f"a {values['kind']} spec is not a {cls.kind} spec")
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - names - {"kind"})
        if unknown:
            raise ValueError(f"unknown {cls.kind} spec fields: {', '.join(unknown)}")
        return cls(**{k: v for k, v in values.items() if k in names})

    def path(self, *parts) -> Path:
        return workspace_path(self.workspace, *parts)


@dataclass(frozen=True, kw_only=True)
class RunOptions(SpecBase):
    """How a run is made, not what it computes (so none of it enters its key): whether a finished run
    of the same key is reused, and the workspace its files land under. Keyword-only, so each kind's
    own fields come first in its constructor."""

    reuse: bool = False
    workspace: str = field(default_factory=default_workspace)


@dataclass(frozen=True, kw_only=True)
class ComputeOptions(RunOptions):
    """RunOptions of the kinds that train a network in the calling process: its device and torch threads."""

    device: str = "cpu"
    threads: Optional[int] = 1


def workspace_path(workspace, *parts) -> Path:
    """A path under `workspace` (an absolute `parts[0]` stands for itself). Spelt relative when the
    workspace is the working directory (so a command's messages read as the user named the paths),
    absolute otherwise; evaluated where the run runs, so on another node it is absolute."""
    relative = Path(*map(str, parts))
    if relative.is_absolute():
        return relative
    workspace = Path(workspace).expanduser().resolve()
    return relative if Path.cwd() == workspace else workspace / relative


def spec_key(kind: str, method: Optional[str], suite: Optional[str], task: Optional[str], seed: Optional[int],
             config: Dict, files: Iterable[str], store=None, register: bool = True) -> str:
    """The key of a run that reads dataset `files`, as the store keys the run it makes (tarp_core.store.keys):
    each file as the store knows it (registering unknown files, so the run finds the same; with `register`
    False, an unknown file by its bytes, as it would be registered: nothing is written), and the encoder
    run `config` names as that run's key. Without a store, the files' bytes."""
    from tarp_core.data.hdf5 import dataset_checksum
    from tarp_core.store import normalize_config

    config = normalize_config(config)
    if store is None:
        return run_key(kind, method, suite, task, seed, config, [dataset_checksum(f) for f in files])
    if register:
        from tarp_core.data.offline import register_datasets

        known, unregistered = register_datasets(store, list(files)), []
    else:
        records = {str(f): store.get_dataset(str(f)) for f in files}
        known = [r.id for r in records.values() if r is not None]
        unregistered = [dataset_checksum(f) for f, r in records.items() if r is None]
    identities, encoder_key = store.key_inputs(kind, config, known)
    return run_key(kind, method, suite, task, seed, config, identities + unregistered, encoder_key)


def stored_state(store, key: str) -> Dict:
    """What the store holds of `key`: {"state": "done" (a completed run), "unfinished" (a run that stopped
    or is running: a reusing run continues it), or "new", "run_id"}."""
    from tarp_core.store import RESUMABLE_STATUSES

    done = store.find_by_key(key, ("completed",))
    if done is not None:
        return {"state": "done", "run_id": done.id}
    unfinished = store.find_by_key(key, tuple(RESUMABLE_STATUSES) + ("running",))
    return {"state": "unfinished", "run_id": unfinished.id} if unfinished is not None else {"state": "new",
                                                                                             "run_id": None}


@dataclass
class Outcome:
    """What one run of a spec gave: its store run, "done" (made now) or "reused" (found by key), and
    the kind's result (a collection's summary, a pretraining's metrics, ...)."""

    run_id: Optional[int]
    status: str = "done"
    result: Any = None


def finished_run(store, key: str, outputs_present=None) -> Optional[int]:
    """The newest completed run with `key` whose output files are still here (`outputs_present(record)`);
    a completed run whose files are gone does not count as done. Without `outputs_present` the run's
    output is what the store holds (its metrics), so a completed run is done."""
    record = store.find_by_key(key, ("completed",))
    if record is None or (outputs_present is not None and not outputs_present(record)):
        return None
    return record.id


def checkpoint_present(record) -> bool:
    return bool(record.checkpoint_path) and os.path.isfile(record.checkpoint_path)
