"""Same command, same seed, same machine: the same numbers, and a record where torch cannot promise it.

`seeded_torch(seed)` runs a block with torch's global RNG (which objectives draw noise from:
reparameterisation, random actions, pairings) seeded from `seed`, on a stream of its own
(not the stream `torch.Generator().manual_seed(seed)` gives, which batches are drawn from), and
gives the caller's RNG state back afterwards.

`watch()` runs a block with `torch.use_deterministic_algorithms(True, warn_only=True)`, so every
op without a deterministic implementation on its device warns instead of silently varying; the
report it yields names those ops afterwards, and `record(run, report)` tags the run with it
(tag "determinism": "exact (cpu, 2 threads)" or "not exact: <ops>"). CPU torch repeats bit for
bit at the same thread count; results at another thread count may differ in the last bits, so
the thread count is part of the record. Other warnings raised in the block are re-issued.
"""

import warnings
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import List

import numpy as np
import torch

_NONDETERMINISTIC = "does not have a deterministic implementation"


def noise_seed(seed: int) -> int:
    """The seed of torch's global RNG for a run seeded `seed` (distinct from `seed` itself)."""
    return int(np.random.SeedSequence([int(seed), 0x7A4F]).generate_state(1)[0])


@contextmanager
def seeded_torch(seed: int):
    """torch's global RNG seeded for this block (CPU state restored after it)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(noise_seed(seed))
        yield


@dataclass
class Report:
    device: str = "cpu"
    threads: int = 1
    ops: List[str] = field(default_factory=list)   # ops that ran without a deterministic implementation

    @property
    def exact(self) -> bool:
        return not self.ops

    def describe(self) -> str:
        if self.exact:
            return f"exact ({self.device}, {self.threads} thread{'s' if self.threads != 1 else ''})"
        return f"not exact ({self.device}): {'; '.join(self.ops)}"


@contextmanager
def watch(device: str = "cpu"):
    """Run the block with deterministic algorithms requested (warn only); yields a Report filled in after."""
    report = Report(device=str(device), threads=torch.get_num_threads())
    enabled = torch.are_deterministic_algorithms_enabled()
    warn_only = torch.is_deterministic_algorithms_warn_only_enabled()
    fill = torch.utils.deterministic.fill_uninitialized_memory
    torch.use_deterministic_algorithms(True, warn_only=True)
    # Deterministic mode also fills every new uninitialised tensor with NaN by default: a whole memory
    # pass over each conv output and gradient (a fifth of a vae step, docs/results.md "The heavy
    # paths") that changes no result, since every op overwrites what it allocates.
    torch.utils.deterministic.fill_uninitialized_memory = False
    pending = []
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                yield report
            finally:
                pending = list(caught)
    finally:
        torch.use_deterministic_algorithms(enabled, warn_only=warn_only)
        torch.utils.deterministic.fill_uninitialized_memory = fill
        for w in pending:
            text = str(w.message)
            if _NONDETERMINISTIC in text:
                op = text.split(_NONDETERMINISTIC)[0].strip().rstrip(".")
                if op not in report.ops:
                    report.ops.append(op)
            else:
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)


def record(run, report: Report) -> None:
    """Tag a store run (anything with .store and .id) with what `report` found; others are skipped."""
    store = getattr(run, "store", None)
    if store is not None and hasattr(store, "tag_run"):
        store.tag_run(run.id, {"determinism": report.describe()})
