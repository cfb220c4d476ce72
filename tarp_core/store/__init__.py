"""The experiment store: every collect, pretrain, transfer and probe run, with its metrics.

`Store(url)` opens (and migrates) the database at an SQLAlchemy URL; see
`tarp_core.store.store` for the run life cycle. Knows nothing of torch.
"""

from tarp_core.store.records import (FINAL_STATUSES, RESUMABLE_STATUSES, RUN_KINDS, RUN_STATUSES,
                                     SUPERVISIONS, ArtifactRecord, DatasetRecord, MetricRow, RunRecord)
from tarp_core.store.store import (ABANDONED_AFTER_S, HEARTBEAT_EVERY_S, ActiveRun, Store, code_version,
                                   normalize_config)

__all__ = [
    "Store", "ActiveRun", "RunRecord", "DatasetRecord", "MetricRow", "ArtifactRecord",
    "RUN_KINDS", "RUN_STATUSES", "FINAL_STATUSES", "RESUMABLE_STATUSES", "SUPERVISIONS",
    "HEARTBEAT_EVERY_S", "ABANDONED_AFTER_S", "code_version", "normalize_config",
]
