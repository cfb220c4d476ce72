"""A run's key: what the run computes, as one stable hash, so "is this run already done?" is one look-up.

    run_key(kind, method, suite, task, seed, config, checksums) -> 32 hex digits

The key hashes the run's kind, suite, task and seed, its config (JSON, keys sorted) and the sorted
identities of the datasets it read (`data_identity`: the key of the collection that wrote a file, else
the file's checksum). Left out are the config entries that do not change what the run
computes (RUNTIME_KEYS: torch threads, device, ...), per kind the entries a run records that
follow from the others or that name files the checksums already cover (DERIVED_KEYS), and entries
added later at the value every earlier run had (LEGACY_VALUES), so that the run
layer (tarp_core.runs) can compute the key of a spec before the run exists, and the store (and
migration 0005) the key of a recorded run from its row, and both agree. The method enters only for
the kinds that name it themselves; a transfer's or probe's method is its encoder's, named in its
config. Imports nothing of torch, nor of the store's tables (the migration calls it).

A run that reads an encoder file from outside tarp (tarp_core.external_encoders) holds its SHA-256
(`encoder.sha256`): that stands for the encoder, not the file's path or name.

A run that reads another run's encoder names it by run id in its config (`"encoder": "5"`,
`"policy-transfer:5"`). That id enters the key as the named run's own key (`encoder_key`), not as
the id: a pretraining made again because its checkpoint was lost (a new id, the same key) is the same
encoder, so the transfers and probes of the first one still count as done.

A dataset a tarp collection wrote stands as that collection's key, not as its bytes: a collection
made again (another machine, a lost file) writes the same episodes, but h5py's LZF filter compresses
the same frames to other bytes each time (liblzf leaves its hash table uninitialised), so the file's
checksum differs from one collection to the next.

Changing what enters a key changes the key of every recorded run: it needs a migration that computes
`runs.key` again (as 0005 and 0006 do), or the runs made before it are never found.
"""

import hashlib
import json
from typing import Iterable, Mapping, Optional

from tarp_core.devices import RUNTIME_KEYS

KEY_LENGTH = 32
# Entries recorded alongside the config that the other entries (or the checksums) determine.
DERIVED_KEYS = {
    # how it was collected; what it holds; where it was written (the same episodes wherever they land)
    "collect": ("workers", "resume", "episodes_in_file", "steps", "path"),
    "expert": ("results",),  # what it trained, recorded at its end
    "pretrain": (),
    # from the encoder and finetune, the suite, the algo, and the demonstrations (their checksums)
    "transfer": ("representation", "action_repeat", "learner", "demos", "demo_dataset", "demo_episodes",
                 "demo_steps", "features.data"),
    "probe": ("encoder_checkpoint", "datasets"),  # the encoder run's file; the data (as checksums)
}
# Entries added after runs were made without them, at the value those runs had: left out of the key at
# that value, so the runs made before the entry existed keep their keys (and a recipe that pins the old
# value finds them done). A run that records another value has a key of its own.
LEGACY_VALUES = {
    "transfer": {"features": "raw",      # frozen features as the encoder gives them (before tarp_core.runs.transfer.features)
                 "sac.augment": "none",  # no random shift (before trained encoders had one)
                 "sac.encoder_tau": 0.05,  # the encoder target's rate, fixed in code before it was recorded
                 "state": "raw",
                 "ppo.augment": "none"},  # PPO's encoder updates on the frames as seen (before issue 38)  # the oracle's state as the env gives it (before Suite.state_scale)
    # the objectives before they followed the paper (issue 33): one encoder for tarp-cql's policy and
    # critics, LayerNorm-ended bisim heads, the paper code's dual step on beta, teacher-forced prediction
    "pretrain": {"cql.critic_encoder": "shared", "bisim.head_norm": True, "pred.beta_update": "beta",
                 "vae.beta_update": "beta", "pred.rollout": "teacher-forced", "pred.context": 1,
                 "pred.skips": "latent",
                 "validation": 0, "validation_every": 1000},  # no episodes held out (before issue 38)
}
METHOD_IN_KEY = ("collect", "expert", "pretrain")


def with_legacy_values(kind: str, config: Mapping) -> dict:
    """A recorded config with the entries added since at the value the run had (LEGACY_VALUES): what a run
    recorded before an entry existed computes, e.g. when it is resumed by today's code."""
    return {**LEGACY_VALUES.get(kind, {}), **dict(config or {})}  # the policy, the expert recipe, the objective
READS_ENCODER = ("transfer", "probe")  # the kinds whose config["encoder"] may name a run (saliency is a probe)
_POLICY_PREFIX = "policy-transfer:"


def encoder_run(kind: str, config: Optional[Mapping]) -> Optional[int]:
    """The id of the run a `kind` run's config["encoder"] names ("5", "policy-transfer:5"), else None."""
    if kind not in READS_ENCODER:
        return None
    value = str(dict(config or {}).get("encoder", ""))
    number = value[len(_POLICY_PREFIX):] if value.startswith(_POLICY_PREFIX) else value
    return int(number) if number.isdigit() else None


def data_identity(checksum: Optional[str], collect_key: Optional[str] = None) -> Optional[str]:
    """What a dataset stands as in the key of a run that read it: the key of the collect run that wrote
    it (see the module docstring), else its file's checksum."""
    return f"collect:{collect_key}" if collect_key else checksum


def _canonical(value):
    """JSON-equal values alike: 100.0 as 100 (JSON compares numbers by value), tuples as lists."""
    if isinstance(value, float) and value.is_integer():
        return int(value)
    if isinstance(value, Mapping):
        return {str(k): _canonical(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_canonical(v) for v in value]
    return value


def key_config(kind: str, config: Optional[Mapping], encoder_key: Optional[str] = None) -> dict:
    """The entries of `config` that enter the key of a run of `kind`; with `encoder_key`, the encoder
    run it names stands as that key."""
    ignored = set(RUNTIME_KEYS) | set(DERIVED_KEYS.get(kind, ()))
    legacy = LEGACY_VALUES.get(kind, {})
    kept = {str(k): _canonical(v) for k, v in dict(config or {}).items()
            if str(k) not in ignored and not (str(k) in legacy and v == legacy[str(k)])}
    if encoder_key is not None and encoder_run(kind, config) is not None:
        prefix = _POLICY_PREFIX if str(kept["encoder"]).startswith(_POLICY_PREFIX) else ""
        kept["encoder"] = f"{prefix}key:{encoder_key}"
    if kind in READS_ENCODER and "encoder.sha256" in kept:  # an encoder file stands as its checksum: the
        # same file under another path or name (another machine, a recipe root moved) is the same encoder
        kept.pop("encoder", None)
        kept.pop("encoder.file", None)
    return kept


def run_key(kind: str, method: Optional[str], suite: Optional[str], task: Optional[str], seed: Optional[int],
            config: Optional[Mapping], checksums: Iterable[str] = (), encoder_key: Optional[str] = None) -> str:
    """The key of a run: a hash of what it computes (see the module docstring). `config` as the store
    reads it back (tarp_core.store.normalize_config); `checksums` the `data_identity` of each dataset it
    reads, any order;
    `encoder_key` the key of the run `encoder_run(kind, config)` names (None: that run has no key, and
    its id stands)."""
    described = {"kind": kind, "method": method if kind in METHOD_IN_KEY else None, "suite": suite,
                 "task": task, "seed": None if seed is None else int(seed),
                 "config": key_config(kind, config, encoder_key), "data": sorted(str(c) for c in checksums)}
    text = json.dumps(described, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:KEY_LENGTH]
