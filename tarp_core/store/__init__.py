"""The experiment store: every collect, pretrain, transfer and probe run, with its metrics.

`Store(url)` opens (and migrates) the database at an SQLAlchemy URL. By concern: store.py the queries (runs,
metrics, datasets, artifacts, tags), active_run.py a running run's metric buffer, heartbeat and end,
job_claims.py the recipe runners' job claims, liveness.py the heartbeat, abandonment and outage
timings, keys.py and row_keys.py run keys, values.py what values are accepted, provenance.py the code
version, engine.py the connections and migrations. Knows nothing of torch.
"""

from tarp_core.store.records import (FINAL_STATUSES, RESUMABLE_STATUSES, RUN_KINDS, RUN_STATUSES,
                                     SUPERVISIONS, ArtifactRecord, DatasetRecord, MetricRow, RunRecord)
from tarp_core.store.active_run import ActiveRun
from tarp_core.store.liveness import ABANDONED_AFTER_S, HEARTBEAT_EVERY_S
from tarp_core.store.provenance import code_version
from tarp_core.store.store import Store
from tarp_core.store.values import normalize_config

__all__ = [
    "Store", "ActiveRun", "RunRecord", "DatasetRecord", "MetricRow", "ArtifactRecord",
    "RUN_KINDS", "RUN_STATUSES", "FINAL_STATUSES", "RESUMABLE_STATUSES", "SUPERVISIONS",
    "HEARTBEAT_EVERY_S", "ABANDONED_AFTER_S", "code_version", "normalize_config",
]
