"""SQLAlchemy 2 models of the experiment store.

These classes describe the head schema for queries; the tables themselves are
created and changed only by the Alembic migrations in `runs.db-schema/`
(a test checks that the two agree). Types are portable: JSON, not SQLite's
text tricks, so the same models work on PostgreSQL.
"""

from datetime import datetime
from typing import Optional

from sqlalchemy import (JSON, BigInteger, DateTime, Float, ForeignKey, Index, Integer, MetaData,
                        String, Text)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

# Named constraints, so that later migrations (SQLite batch mode included) can refer to them.
NAMING_CONVENTION = {
    "ix": "ix_%(table_name)s_%(column_0_N_name)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}

# A 64-bit id on servers; plain INTEGER on SQLite, where only that is the auto-incrementing rowid.
BigId = BigInteger().with_variant(Integer(), "sqlite")

Timestamp = DateTime(timezone=True)


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING_CONVENTION)


class Run(Base):
    __tablename__ = "runs"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    kind: Mapped[str] = mapped_column(String(16))
    method: Mapped[Optional[str]] = mapped_column(String(255))  # may be a policy spec with a path
    suite: Mapped[Optional[str]] = mapped_column(String(32))
    task: Mapped[Optional[str]] = mapped_column(String(255))  # may list several tasks
    seed: Mapped[Optional[int]] = mapped_column(Integer)
    config: Mapped[dict] = mapped_column(JSON)
    status: Mapped[str] = mapped_column(String(16))
    error: Mapped[Optional[str]] = mapped_column(Text)
    created_at: Mapped[datetime] = mapped_column(Timestamp)
    started_at: Mapped[Optional[datetime]] = mapped_column(Timestamp)
    ended_at: Mapped[Optional[datetime]] = mapped_column(Timestamp)
    heartbeat_at: Mapped[Optional[datetime]] = mapped_column(Timestamp)
    host: Mapped[Optional[str]] = mapped_column(String(255))
    code_version: Mapped[Optional[str]] = mapped_column(String(64))
    parent_id: Mapped[Optional[int]] = mapped_column(ForeignKey("runs.id", ondelete="SET NULL"))
    checkpoint_path: Mapped[Optional[str]] = mapped_column(Text)
    pid: Mapped[Optional[int]] = mapped_column(Integer)  # the process running it (set on start, resume)
    key: Mapped[Optional[str]] = mapped_column(String(64))  # what it computes (tarp_core.store.keys.run_key)

    __table_args__ = (
        Index("ix_runs_key", "key"),
        Index("ix_runs_kind_suite_task", "kind", "suite", "task"),
        Index("ix_runs_parent_id", "parent_id"),
        Index("ix_runs_status", "status"),
    )


class Metric(Base):
    __tablename__ = "metrics"

    id: Mapped[int] = mapped_column(BigId, primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    step: Mapped[int] = mapped_column(BigInteger)
    key: Mapped[str] = mapped_column(String(128))
    value: Mapped[float] = mapped_column(Float)
    wall_time: Mapped[float] = mapped_column(Float)  # seconds since the epoch

    __table_args__ = (Index("ix_metrics_run_id_key_step", "run_id", "key", "step"),)


class Dataset(Base):
    __tablename__ = "datasets"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    path: Mapped[str] = mapped_column(String(1024), unique=True)  # absolute, resolved
    suite: Mapped[str] = mapped_column(String(32))
    task: Mapped[str] = mapped_column(String(64))
    policy: Mapped[str] = mapped_column(String(255))
    episodes: Mapped[int] = mapped_column(Integer)
    steps: Mapped[int] = mapped_column(BigInteger)
    size_bytes: Mapped[int] = mapped_column(BigInteger)
    checksum: Mapped[str] = mapped_column(String(128))
    supervision: Mapped[str] = mapped_column(String(32))
    collect_run_id: Mapped[Optional[int]] = mapped_column(ForeignKey("runs.id", ondelete="SET NULL"))
    created_at: Mapped[datetime] = mapped_column(Timestamp)
    updated_at: Mapped[datetime] = mapped_column(Timestamp)

    __table_args__ = (Index("ix_datasets_suite_task", "suite", "task"),)


class RunDataset(Base):
    __tablename__ = "run_datasets"

    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"), primary_key=True)
    dataset_id: Mapped[int] = mapped_column(ForeignKey("datasets.id", ondelete="CASCADE"),
                                            primary_key=True)

    __table_args__ = (Index("ix_run_datasets_dataset_id", "dataset_id"),)


class Artifact(Base):
    __tablename__ = "artifacts"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    kind: Mapped[str] = mapped_column(String(32))
    path: Mapped[str] = mapped_column(Text)
    created_at: Mapped[datetime] = mapped_column(Timestamp)

    __table_args__ = (Index("ix_artifacts_run_id", "run_id"),)


class RunTag(Base):
    """A label on a run, e.g. recipe=data-quality-dmc, or data-quality-dmc/data=random: which study a
    run belongs to and which variant of it. Labels are not configuration: a run reused by a second
    study gets that study's tags too."""

    __tablename__ = "run_tags"

    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"), primary_key=True)
    key: Mapped[str] = mapped_column(String(128), primary_key=True)
    value: Mapped[str] = mapped_column(String(255), primary_key=True)

    __table_args__ = (Index("ix_run_tags_key_value", "key", "value"),)


class StoreInfo(Base):
    """One row: the store's uid, a UUID made once per database by migration 0003, so that a file
    written for a run (a checkpoint) can say which store that run lives in."""

    __tablename__ = "store_info"

    uid: Mapped[str] = mapped_column(String(36), primary_key=True)
    created_at: Mapped[datetime] = mapped_column(Timestamp)


class JobClaim(Base):
    """Which runner is doing a recipe job now: the job's key, the claiming process and how long its
    claim holds (`lease_until`, pushed forward by the runner's heartbeat). A claim whose lease ran out
    (its runner died) may be taken over; two runners of one recipe never do the same job at once."""

    __tablename__ = "job_claims"

    key: Mapped[str] = mapped_column(String(255), primary_key=True)
    owner: Mapped[str] = mapped_column(String(128))
    host: Mapped[Optional[str]] = mapped_column(String(255), nullable=True)
    pid: Mapped[Optional[int]] = mapped_column(Integer, nullable=True)
    claimed_at: Mapped[datetime] = mapped_column(Timestamp)
    lease_until: Mapped[datetime] = mapped_column(Timestamp)
