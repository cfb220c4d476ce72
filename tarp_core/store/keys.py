"""A run's key: what the run computes, as one stable hash, so "is this run already done?" is one look-up.

    run_key(kind, method, suite, task, seed, config, checksums) -> 32 hex digits

The key hashes the run's kind, suite, task and seed, its config (JSON, keys sorted) and the sorted
checksums of the datasets it read. Left out are the config entries that do not change what the run
computes (RUNTIME_KEYS: torch threads, device, ...) and, per kind, the entries a run records that
follow from the others or that name files the checksums already cover (DERIVED_KEYS), so that the run
layer (tarp_core.runs) can compute the key of a spec before the run exists, and the store (and
migration 0005) the key of a recorded run from its row, and both agree. The method enters only for
the kinds that name it themselves; a transfer's or probe's method is its encoder's, named in its
config. Imports nothing of torch, nor of the store's tables (the migration calls it).

Changing what enters a key changes the key of every recorded run: it needs a migration that computes
`runs.key` again (as 0005 does), or the runs made before it are never found.
"""

import hashlib
import json
from typing import Iterable, Mapping, Optional

from tarp_core.devices import RUNTIME_KEYS

KEY_LENGTH = 32
# Entries recorded alongside the config that the other entries (or the checksums) determine.
DERIVED_KEYS = {
    "collect": ("workers", "resume", "episodes_in_file", "steps"),  # how it was collected; what it holds
    "expert": ("results",),  # what it trained, recorded at its end
    "pretrain": (),
    # from the encoder and finetune, the suite, the algo, and the demonstrations (their checksums)
    "transfer": ("representation", "action_repeat", "learner", "demos", "demo_dataset", "demo_episodes",
                 "demo_steps"),
    "probe": ("encoder_checkpoint", "datasets"),  # the encoder run's file; the data (as checksums)
}
METHOD_IN_KEY = ("collect", "expert", "pretrain")  # the policy, the expert recipe, the objective


def _canonical(value):
    """JSON-equal values alike: 100.0 as 100 (JSON compares numbers by value), tuples as lists."""
    if isinstance(value, float) and value.is_integer():
        return int(value)
    if isinstance(value, Mapping):
        return {str(k): _canonical(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_canonical(v) for v in value]
    return value


def key_config(kind: str, config: Optional[Mapping]) -> dict:
    """The entries of `config` that enter the key of a run of `kind`."""
    ignored = set(RUNTIME_KEYS) | set(DERIVED_KEYS.get(kind, ()))
    return {str(k): _canonical(v) for k, v in dict(config or {}).items() if str(k) not in ignored}


def run_key(kind: str, method: Optional[str], suite: Optional[str], task: Optional[str], seed: Optional[int],
            config: Optional[Mapping], checksums: Iterable[str] = ()) -> str:
    """The key of a run: a hash of what it computes (see the module docstring). `config` as the store
    reads it back (tarp_core.store.normalize_config); `checksums` of the datasets it reads, any order."""
    described = {"kind": kind, "method": method if kind in METHOD_IN_KEY else None, "suite": suite,
                 "task": task, "seed": None if seed is None else int(seed),
                 "config": key_config(kind, config), "data": sorted(str(c) for c in checksums)}
    text = json.dumps(described, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:KEY_LENGTH]
