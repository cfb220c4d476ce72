"""Plain, immutable views of store rows, detached from any database session."""

from dataclasses import asdict, dataclass
from datetime import datetime, timezone
from typing import Optional

RUN_KINDS = ("collect", "expert", "pretrain", "transfer", "probe")
# "abandoned" is never written: it is how a run recorded "running" reads once its heartbeat is older
# than the store's abandoned_after_s (its process died without recording an end, e.g. SIGKILL).
RUN_STATUSES = ("running", "completed", "failed", "interrupted", "abandoned")
FINAL_STATUSES = ("completed", "failed", "interrupted")
RESUMABLE_STATUSES = ("interrupted", "failed", "abandoned")
SUPERVISIONS = ("rewards", "demonstrations")


def utc(value: Optional[datetime]) -> Optional[datetime]:
    """Timezone-aware UTC (SQLite hands back naive datetimes that were written as UTC)."""
    if value is None:
        return None
    return value.replace(tzinfo=timezone.utc) if value.tzinfo is None else value.astimezone(timezone.utc)


def _jsonable(record) -> dict:
    out = asdict(record)
    for name, value in out.items():
        if isinstance(value, datetime):
            out[name] = value.isoformat()
    return out


@dataclass(frozen=True)
class RunRecord:
    id: int
    kind: str
    method: Optional[str]
    suite: Optional[str]
    task: Optional[str]
    seed: Optional[int]
    config: dict
    status: str
    error: Optional[str]
    created_at: datetime
    started_at: Optional[datetime]
    ended_at: Optional[datetime]
    heartbeat_at: Optional[datetime]
    host: Optional[str]
    code_version: Optional[str]
    parent_id: Optional[int]
    checkpoint_path: Optional[str]
    pid: Optional[int] = None
    key: Optional[str] = None  # tarp_core.store.keys.run_key of what it computes

    @classmethod
    def from_row(cls, row, abandoned_before: Optional[datetime] = None) -> "RunRecord":
        """The record of a `runs` row; with `abandoned_before`, a running row whose last sign of
        life (heartbeat, else start) is older than that moment reads as status "abandoned"."""
        status = row.status
        if status == "running" and abandoned_before is not None:
            alive_at = utc(row.heartbeat_at or row.started_at or row.created_at)
            if alive_at is not None and alive_at < abandoned_before:
                status = "abandoned"
        return cls(id=row.id, kind=row.kind, method=row.method, suite=row.suite, task=row.task,
                   seed=row.seed, config=dict(row.config or {}), status=status, error=row.error,
                   created_at=utc(row.created_at), started_at=utc(row.started_at),
                   ended_at=utc(row.ended_at), heartbeat_at=utc(row.heartbeat_at), host=row.host,
                   code_version=row.code_version, parent_id=row.parent_id,
                   checkpoint_path=row.checkpoint_path, pid=getattr(row, "pid", None),
                   key=getattr(row, "key", None))

    @property
    def duration_s(self) -> Optional[float]:
        """Seconds from start to end, or to now while the run is still running (to its last
        heartbeat once it is abandoned)."""
        if self.started_at is None:
            return None
        end = self.ended_at or (self.heartbeat_at if self.status == "abandoned" else None) \
            or datetime.now(timezone.utc)
        return max(0.0, (end - self.started_at).total_seconds())

    def to_json(self) -> dict:
        return _jsonable(self)


@dataclass(frozen=True)
class DatasetRecord:
    id: int
    path: str
    suite: str
    task: str
    policy: str
    episodes: int
    steps: int
    size_bytes: int
    checksum: str
    supervision: str
    collect_run_id: Optional[int]
    created_at: datetime
    updated_at: Optional[datetime] = None

    @classmethod
    def from_row(cls, row) -> "DatasetRecord":
        return cls(id=row.id, path=row.path, suite=row.suite, task=row.task, policy=row.policy,
                   episodes=row.episodes, steps=row.steps, size_bytes=row.size_bytes,
                   checksum=row.checksum, supervision=row.supervision,
                   collect_run_id=row.collect_run_id, created_at=utc(row.created_at),
                   updated_at=utc(row.updated_at))

    def to_json(self) -> dict:
        return _jsonable(self)


@dataclass(frozen=True)
class MetricRow:
    step: int
    key: str
    value: float
    wall_time: float


@dataclass(frozen=True)
class ArtifactRecord:
    id: int
    run_id: int
    kind: str
    path: str
    created_at: datetime

    @classmethod
    def from_row(cls, row) -> "ArtifactRecord":
        return cls(id=row.id, run_id=row.run_id, kind=row.kind, path=row.path,
                   created_at=utc(row.created_at))

    def to_json(self) -> dict:
        return _jsonable(self)
