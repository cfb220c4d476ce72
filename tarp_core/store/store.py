"""The experiment store: runs, their metrics, datasets and artifacts.

    store = Store("sqlite:///runs.db")
    with store.run(kind="pretrain", method="atc", suite="dmc", seed=0, config=cfg) as run:
        run.log(step, {"loss": 0.3})

A run is recorded as running when it starts, and as completed, failed (with the
error) or interrupted when it ends. Metrics are buffered and written in batches.
While a run is open its process renews the run's heartbeat (a background thread, every
HEARTBEAT_EVERY_S); a run still recorded running whose heartbeat is older than
ABANDONED_AFTER_S reads as "abandoned" (its process died without recording an end), and
`Store.resume_run` sets an abandoned, interrupted or failed run running again.
"""

import atexit
import json
import math
import os
import re
import socket
import threading
import time
import weakref
from contextlib import contextmanager
from datetime import datetime, timedelta, timezone
from functools import lru_cache
from pathlib import Path, PurePath
from typing import Dict, Iterable, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
from sqlalchemy import and_, delete, func, insert, or_, select, update

from tarp_core.errors import BadInput, unknown
from tarp_core.store.engine import (create_store_engine, display_url, head_revisions, migrate, parse_url,
                                   reachable_revisions, write_engine)
from tarp_core.store.keys import data_identity, encoder_run, run_key
from tarp_core.store.models import Artifact, Dataset, JobClaim, Metric, Run, RunDataset, RunTag, StoreInfo
from tarp_core.store.records import (FINAL_STATUSES, RESUMABLE_STATUSES, RUN_KINDS, RUN_STATUSES,
                                     SUPERVISIONS, ArtifactRecord, DatasetRecord, MetricRow, RunRecord)

RUNS, METRICS, DATASETS = Run.__table__, Metric.__table__, Dataset.__table__
RUN_DATASETS, ARTIFACTS, RUN_TAGS = RunDataset.__table__, Artifact.__table__, RunTag.__table__
STORE_INFO, CLAIMS = StoreInfo.__table__, JobClaim.__table__

# An open run's process writes its heartbeat at least this often (a background thread does it
# when the run logs nothing for that long).
HEARTBEAT_EVERY_S = 10.0
# A run recorded running whose heartbeat is older than this reads as abandoned: three missed
# beats plus a margin for a busy machine and for clock skew between the hosts of one store.
# Read at each query, so a test may patch it; a Store(abandoned_after_s=...) overrides it.
ABANDONED_AFTER_S = float(os.environ.get("TARP_ABANDONED_AFTER_S", 3 * HEARTBEAT_EVERY_S + 30.0))
# A runner renews its job claims every third of this; a dead runner's claims expire after it
# (TARP_CLAIM_LEASE_S). Long enough that when a claim expires, the runs its runner had open already
# read as abandoned (renewed up to a third of the lease before the death, while the run's last
# heartbeat is at most HEARTBEAT_EVERY_S old), so the runner that takes the claim over resumes them.
CLAIM_LEASE_S = float(os.environ.get("TARP_CLAIM_LEASE_S", 1.5 * ABANDONED_AFTER_S + HEARTBEAT_EVERY_S))
MAX_KEY_LENGTH = 128
# A store the run cannot reach (a database server restarting, a network blip) is waited for this long,
# retried with backoff, before the run fails; its metric rows stay buffered meanwhile (TARP_STORE_OUTAGE_S).
STORE_OUTAGE_S = float(os.environ.get("TARP_STORE_OUTAGE_S", 300.0))
RETRY_FIRST_S, RETRY_MAX_S = 0.5, 16.0


def _transient(err: BaseException) -> bool:
    """Whether a store error is the database being away for a while (worth retrying), not a bad request."""
    from sqlalchemy.exc import DBAPIError, InterfaceError, OperationalError

    return isinstance(err, (OperationalError, InterfaceError)) or (
        isinstance(err, DBAPIError) and bool(getattr(err, "connection_invalidated", False)))


_EXITING = threading.Event()  # set at interpreter exit: nothing waits for a store that is away any more


def _retrying(action):
    """action(), retried with doubling waits while the store is away, for up to STORE_OUTAGE_S (at exit: once;
    a process ending must not wait minutes for a store that is gone, e.g. a test's server stopped)."""
    delay, deadline = RETRY_FIRST_S, time.monotonic() + (0.0 if _EXITING.is_set() else STORE_OUTAGE_S)
    while True:
        try:
            return action()
        except Exception as err:  # noqa: BLE001 - only transient ones are retried
            if not _transient(err) or time.monotonic() + delay > deadline:
                raise
            time.sleep(delay)
            delay = min(2 * delay, RETRY_MAX_S)


def _now() -> datetime:
    return datetime.now(timezone.utc)


class Store:
    """The experiment store at an SQLAlchemy URL, migrated to the head schema on open.

    `flush_rows` and `flush_seconds` set how metrics are batched: a run's buffer is
    written when it holds that many rows or when that long has passed since the last
    write, and always when the run ends.
    """

    def __init__(self, url: str = "sqlite:///runs.db", *, flush_rows: int = 200,
                 flush_seconds: float = 5.0, abandoned_after_s: Optional[float] = None, read_only: bool = False):
        self.url = str(url)
        self.flush_rows = int(flush_rows)
        self.flush_seconds = float(flush_seconds)
        self._abandoned_after_s = None if abandoned_after_s is None else float(abandoned_after_s)
        self.read_only = bool(read_only)
        self.display_url = display_url(parse_url(self.url))  # the driver named, as the engine opens it
        self._uid: Optional[str] = None
        self._open_runs: "weakref.WeakSet[ActiveRun]" = weakref.WeakSet()
        self._copy_dir: Optional[str] = None
        self._engine = create_store_engine(self.url, read_only=self.read_only)
        if self.read_only:
            self._engine = self._current_schema_to_read(self._engine)
        else:
            migrate(self._engine)
        self._writer = write_engine(self._engine)

    def _current_schema_to_read(self, engine):
        """A read-only store at this tarp's schema: itself, else (an older SQLite store) a migrated copy in a
        folder of its own, so that reading never upgrades the file in place. A PostgreSQL store is migrated
        by the first command that writes to it."""
        if reachable_revisions(engine, self.display_url) == head_revisions():
            return engine
        engine.dispose()
        if engine.dialect.name != "sqlite":
            raise BadInput(f"store {self.display_url} has an older schema than this tarp reads; any writing "
                           "command (tarp runs list does not write, tarp collect does) upgrades it")
        import shutil
        import tempfile

        from tarp_core.store.backup import backup_sqlite_store

        self._copy_dir = tempfile.mkdtemp(prefix="tarp-store-copy-")
        atexit.register(shutil.rmtree, self._copy_dir, True)
        copy = backup_sqlite_store(self.url, Path(self._copy_dir) / "store.db")
        migrated = create_store_engine(f"sqlite:///{copy}")
        migrate(migrated)
        return migrated

    # A Store travels to worker processes by its URL and reopens there.
    def __reduce__(self):
        return (_reopen, (self.url, self.flush_rows, self.flush_seconds, self._abandoned_after_s, self.read_only))

    def __repr__(self) -> str:
        return f"Store({self.display_url!r})"

    def close(self) -> None:
        """Release the database connections; runs left open stop their background heartbeat
        (they still log, and reconnect, if used again)."""
        for run in list(self._open_runs):
            run._stop_heartbeat()
        self._engine.dispose()

    @property
    def abandoned_after_s(self) -> float:
        """Seconds without a heartbeat after which a running run reads as abandoned."""
        return ABANDONED_AFTER_S if self._abandoned_after_s is None else self._abandoned_after_s

    @property
    def uid(self) -> str:
        """A stable unique id of this store: a UUID made once per database (by migration 0003,
        which also gives one to a store made before it), the same from every process and host that
        opens the store, and new for a new database, even at the same URL. A checkpoint records it
        to say which store wrote it, so a run resumed against another store can be refused."""
        if self._uid is None:
            with self._engine.connect() as conn:
                self._uid = str(conn.execute(select(STORE_INFO.c.uid)).scalar_one())
        return self._uid

    def __enter__(self) -> "Store":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- runs -----------------------------------------------------------------------------

    def start_run(self, kind: str, method: Optional[str] = None, suite: Optional[str] = None,
                  task: Optional[str] = None, seed: Optional[int] = None,
                  config: Optional[Mapping] = None, parent_id: Optional[int] = None) -> "ActiveRun":
        """Record a new run as running and return the handle that logs to it."""
        if kind not in RUN_KINDS:
            raise unknown("run kind", kind, RUN_KINDS)
        if seed is not None and not isinstance(seed, (int, np.integer)):
            raise BadInput(f"seed must be an integer, got {seed!r}")
        config = normalize_config(config or {})
        now = _now()
        with self._writer.begin() as conn:
            if parent_id is not None:
                self._require_run(conn, parent_id, what="parent run")
            run_id = conn.execute(insert(RUNS).values(
                kind=kind, method=method, suite=suite, task=task,
                seed=None if seed is None else int(seed), config=config, status="running",
                created_at=now, started_at=now, heartbeat_at=now, host=socket.gethostname(),
                pid=os.getpid(), code_version=code_version(), parent_id=parent_id)).inserted_primary_key[0]
            _store_key(conn, run_id)
        return ActiveRun(self, int(run_id), config)

    def resume_run(self, run_id: int, config: Optional[Mapping] = None) -> "ActiveRun":
        """Reopen an interrupted, failed or abandoned run and return its handle, as `start_run` does.

        The run is set running again in one transaction that holds the row (so of two processes
        resuming the same run, one wins and the other gets BadInput): status running, error and
        ended_at cleared, heartbeat now, host and pid this process; its id, started_at, metrics,
        tags, datasets and artifacts are kept (use `ActiveRun.truncate_metrics` to drop the rows
        logged after the checkpoint it continues from). `config`, when given, is merged into the
        stored config, as `ActiveRun.update_config` does. A completed run, or a running one whose
        heartbeat is fresh (its process is alive), is refused with BadInput naming the run and its
        status; so is an unknown id.
        """
        run_id = int(run_id)
        extra = normalize_config(config or {})
        now = _now()
        with self._writer.begin() as conn:
            row = conn.execute(select(RUNS).where(RUNS.c.id == run_id).with_for_update()).first()
            if row is None:
                raise BadInput(f"no run with id {run_id} in {self.display_url}")
            status = RunRecord.from_row(row, self._abandoned_before()).status
            if status not in RESUMABLE_STATUSES:
                why = ("its process is alive (heartbeat within the last "
                       f"{self.abandoned_after_s:g} s)" if status == "running" else "it is done")
                raise BadInput(f"run {run_id} is {status} and cannot be resumed: {why}; "
                               f"only {', '.join(RESUMABLE_STATUSES)} runs can")
            merged = {**(row.config or {}), **extra}
            conn.execute(update(RUNS).where(RUNS.c.id == run_id).values(
                status="running", error=None, ended_at=None, heartbeat_at=now,
                host=socket.gethostname(), pid=os.getpid(), config=merged))
            _store_key(conn, run_id)
        return ActiveRun(self, run_id, merged)

    @contextmanager
    def run(self, kind: str, method: Optional[str] = None, suite: Optional[str] = None,
            task: Optional[str] = None, seed: Optional[int] = None,
            config: Optional[Mapping] = None, parent_id: Optional[int] = None):
        """`start_run` as a context manager that records how the run ended."""
        active = self.start_run(kind, method=method, suite=suite, task=task, seed=seed,
                                config=config, parent_id=parent_id)
        with active:
            yield active

    def get_run(self, run_id: int) -> RunRecord:
        """The run with this id (status "abandoned" for a running run whose heartbeat stopped);
        BadInput for an unknown id."""
        with self._engine.connect() as conn:
            return self._record(self._require_run(conn, run_id))

    def list_runs(self, kind: Optional[str] = None, suite: Optional[str] = None,
                  task: Optional[str] = None, method: Optional[str] = None,
                  status: Optional[str] = None, ids: Optional[Iterable[int]] = None,
                  parent_id: Optional[int] = None) -> List[RunRecord]:
        """Runs matching every filter given, ordered by id."""
        if kind is not None and kind not in RUN_KINDS:
            raise unknown("run kind", kind, RUN_KINDS)
        if status is not None and status not in RUN_STATUSES:
            raise unknown("run status", status, RUN_STATUSES)
        query = select(RUNS).order_by(RUNS.c.id)
        for column, value in (("kind", kind), ("suite", suite), ("task", task), ("method", method),
                              ("parent_id", parent_id)):
            if value is not None:
                query = query.where(RUNS.c[column] == value)
        cutoff = self._abandoned_before()
        if status in ("running", "abandoned"):
            alive_at = func.coalesce(RUNS.c.heartbeat_at, RUNS.c.started_at, RUNS.c.created_at)
            query = query.where(RUNS.c.status == "running",
                                alive_at < cutoff if status == "abandoned" else alive_at >= cutoff)
        elif status is not None:
            query = query.where(RUNS.c.status == status)
        if ids is not None:
            query = query.where(RUNS.c.id.in_([int(i) for i in ids]))
        with self._engine.connect() as conn:
            return [RunRecord.from_row(row, cutoff) for row in conn.execute(query)]

    def key_inputs(self, kind: str, config: Mapping, dataset_ids: Iterable[int]) -> Tuple[List[str], Optional[str]]:
        """(the data identities, the encoder run's key) that a `kind` run with `config` reading these
        datasets gets in its key, as the store keys it: for tarp_core.store.keys.run_key before the run exists."""
        with self._engine.connect() as conn:
            return _key_inputs(conn, kind, normalize_config(config), list(dataset_ids))

    def find_by_key(self, key: str, statuses: Sequence[str] = ("completed",)) -> Optional[RunRecord]:
        """The newest run with this key (tarp_core.store.keys.run_key) in one of `statuses` ("abandoned"
        included: a running run whose heartbeat stopped), or None."""
        for status in statuses:
            if status not in RUN_STATUSES:
                raise unknown("run status", status, RUN_STATUSES)
        cutoff = self._abandoned_before()
        with self._engine.connect() as conn:
            rows = conn.execute(select(RUNS).where(RUNS.c.key == str(key)).order_by(RUNS.c.id.desc())).all()
        for row in rows:
            record = RunRecord.from_row(row, cutoff)
            if record.status in statuses:
                return record
        return None

    # ---- metrics --------------------------------------------------------------------------

    def metrics(self, run_id: int, key: Optional[str] = None) -> List[MetricRow]:
        """A run's metric rows ordered by step (then key, then order written)."""
        query = (select(METRICS.c.step, METRICS.c.key, METRICS.c.value, METRICS.c.wall_time)
                 .where(METRICS.c.run_id == run_id)
                 .order_by(METRICS.c.step, METRICS.c.key, METRICS.c.id))
        if key is not None:
            query = query.where(METRICS.c.key == key)
        with self._engine.connect() as conn:
            return [MetricRow(int(r.step), r.key, float(r.value), float(r.wall_time))
                    for r in conn.execute(query)]

    def metric_series(self, run_ids: Iterable[int], key: str) -> Dict[int, Tuple[np.ndarray, np.ndarray]]:
        """For each run id, (steps int64, values float64) of one key, sorted by step.

        Every requested run appears; a run that never logged the key has empty arrays.
        """
        run_ids = [int(i) for i in run_ids]
        query = (select(METRICS.c.run_id, METRICS.c.step, METRICS.c.value)
                 .where(METRICS.c.run_id.in_(run_ids), METRICS.c.key == key)
                 .order_by(METRICS.c.run_id, METRICS.c.step, METRICS.c.id))
        grouped: Dict[int, Tuple[list, list]] = {run_id: ([], []) for run_id in run_ids}
        with self._engine.connect() as conn:
            for run_id, step, value in conn.execute(query):
                steps, values = grouped[run_id]
                steps.append(step)
                values.append(value)
        return {run_id: (np.asarray(steps, dtype=np.int64), np.asarray(values, dtype=np.float64))
                for run_id, (steps, values) in grouped.items()}

    def metric_keys(self, run_id: int) -> List[str]:
        query = select(METRICS.c.key).where(METRICS.c.run_id == run_id).distinct().order_by(METRICS.c.key)
        with self._engine.connect() as conn:
            return list(conn.execute(query).scalars())

    def last_metrics(self, run_id: int) -> Dict[str, MetricRow]:
        """The row at the highest step of each metric key of a run (the latest written on ties)."""
        last_step = (select(METRICS.c.key, func.max(METRICS.c.step).label("step"))
                     .where(METRICS.c.run_id == run_id).group_by(METRICS.c.key).subquery())
        query = (select(METRICS.c.step, METRICS.c.key, METRICS.c.value, METRICS.c.wall_time)
                 .join(last_step, and_(METRICS.c.key == last_step.c.key,
                                       METRICS.c.step == last_step.c.step))
                 .where(METRICS.c.run_id == run_id).order_by(METRICS.c.key, METRICS.c.id))
        with self._engine.connect() as conn:
            return {r.key: MetricRow(int(r.step), r.key, float(r.value), float(r.wall_time))
                    for r in conn.execute(query)}

    # ---- datasets -------------------------------------------------------------------------

    def register_dataset(self, path, suite: str, task: str, policy: str, episodes: int, steps: int,
                         size_bytes: int, checksum: str, collect_run_id: Optional[int] = None,
                         supervision: str = "rewards") -> int:
        """Insert or update the dataset at `path` (keyed on its absolute path); returns its id.

        Re-registering a file updates its fields; a `collect_run_id` of None keeps the
        collect run recorded before.
        """
        if supervision not in SUPERVISIONS:
            raise unknown("supervision", supervision, SUPERVISIONS)
        fields = dict(suite=suite, task=task, policy=policy, episodes=int(episodes), steps=int(steps),
                      size_bytes=int(size_bytes), checksum=str(checksum), supervision=supervision)
        if collect_run_id is not None:
            fields["collect_run_id"] = int(collect_run_id)
        key = _dataset_path(path)
        now = _now()
        with self._writer.begin() as conn:
            if collect_run_id is not None:
                self._require_run(conn, collect_run_id, what="collect run")
            upsert = _conflict_insert(conn, DATASETS)
            if upsert is not None:  # one statement: two processes registering one file cannot collide
                statement = upsert.values(path=key, created_at=now, updated_at=now, **fields)
                statement = statement.on_conflict_do_update(index_elements=[DATASETS.c.path],
                                                            set_=dict(updated_at=now, **fields))
                return int(conn.execute(statement.returning(DATASETS.c.id)).scalar_one())
            existing = conn.execute(select(DATASETS.c.id).where(DATASETS.c.path == key)).scalar()
            if existing is not None:
                conn.execute(update(DATASETS).where(DATASETS.c.id == existing)
                             .values(updated_at=now, **fields))
                return int(existing)
            return int(conn.execute(insert(DATASETS).values(
                path=key, created_at=now, updated_at=now, **fields)).inserted_primary_key[0])

    def list_datasets(self, suite: Optional[str] = None, task: Optional[str] = None) -> List[DatasetRecord]:
        query = select(DATASETS).order_by(DATASETS.c.id)
        if suite is not None:
            query = query.where(DATASETS.c.suite == suite)
        if task is not None:
            query = query.where(DATASETS.c.task == task)
        with self._engine.connect() as conn:
            return [DatasetRecord.from_row(row) for row in conn.execute(query)]

    def get_dataset(self, path_or_id: Union[int, str, PurePath]) -> Optional[DatasetRecord]:
        """The dataset with this id or path, or None.

        An int is an id; a string of digits is an id unless a file of that name exists.
        """
        if isinstance(path_or_id, (int, np.integer)) or (
                isinstance(path_or_id, str) and path_or_id.isdigit() and not os.path.exists(path_or_id)):
            where = DATASETS.c.id == int(path_or_id)
        else:
            where = DATASETS.c.path == _dataset_path(path_or_id)
        with self._engine.connect() as conn:
            row = conn.execute(select(DATASETS).where(where)).first()
        return None if row is None else DatasetRecord.from_row(row)

    def run_datasets(self, run_id: int) -> List[DatasetRecord]:
        query = (select(DATASETS).join(RUN_DATASETS, RUN_DATASETS.c.dataset_id == DATASETS.c.id)
                 .where(RUN_DATASETS.c.run_id == run_id).order_by(DATASETS.c.id))
        with self._engine.connect() as conn:
            return [DatasetRecord.from_row(row) for row in conn.execute(query)]

    def dataset_runs(self, dataset_id: int) -> List[RunRecord]:
        """The runs that used a dataset, ordered by id."""
        query = (select(RUNS).join(RUN_DATASETS, RUN_DATASETS.c.run_id == RUNS.c.id)
                 .where(RUN_DATASETS.c.dataset_id == dataset_id).order_by(RUNS.c.id))
        with self._engine.connect() as conn:
            return [self._record(row) for row in conn.execute(query)]

    # ---- artifacts ------------------------------------------------------------------------

    def artifacts(self, run_id: int, kind: Optional[str] = None) -> List[ArtifactRecord]:
        query = select(ARTIFACTS).where(ARTIFACTS.c.run_id == run_id).order_by(ARTIFACTS.c.id)
        if kind is not None:
            query = query.where(ARTIFACTS.c.kind == kind)
        with self._engine.connect() as conn:
            return [ArtifactRecord.from_row(row) for row in conn.execute(query)]

    # ---- tags -----------------------------------------------------------------------------

    def tag_run(self, run_id: int, tags: Mapping[str, str]) -> None:
        """Label a run (key -> value); a label it already has is kept once."""
        with self._write() as conn:
            self._require_run(conn, run_id)
            rows = [{"run_id": int(run_id), "key": str(k), "value": str(v)} for k, v in tags.items()]
            _insert_once(conn, RUN_TAGS, rows, select(RUN_TAGS).where(RUN_TAGS.c.run_id == int(run_id)),
                         ("run_id", "key", "value"))

    def run_tags(self, run_id: int) -> Dict[str, List[str]]:
        """A run's labels: key -> its values, sorted."""
        query = select(RUN_TAGS).where(RUN_TAGS.c.run_id == int(run_id)).order_by(RUN_TAGS.c.key, RUN_TAGS.c.value)
        tags: Dict[str, List[str]] = {}
        with self._engine.connect() as conn:
            for row in conn.execute(query):
                tags.setdefault(row.key, []).append(row.value)
        return tags

    def tagged_runs(self, key: str, value: Optional[str] = None) -> List[int]:
        """Ids of the runs labelled `key` (= `value`, when given), ascending."""
        query = select(RUN_TAGS.c.run_id).where(RUN_TAGS.c.key == key).distinct().order_by(RUN_TAGS.c.run_id)
        if value is not None:
            query = query.where(RUN_TAGS.c.value == value)
        with self._engine.connect() as conn:
            return [int(r) for r in conn.execute(query).scalars()]

    # ---- internals used by ActiveRun ------------------------------------------------------

    def _abandoned_before(self) -> datetime:
        return _now() - timedelta(seconds=self.abandoned_after_s)

    def _record(self, row) -> RunRecord:
        return RunRecord.from_row(row, self._abandoned_before())

    def _require_run(self, conn, run_id, what: str = "run"):
        row = conn.execute(select(RUNS).where(RUNS.c.id == int(run_id))).first()
        if row is None:
            raise BadInput(f"no {what} with id {run_id} in {self.display_url}")
        return row

    def _write(self):
        return self._writer.begin()

    # ---- job claims: two runners of one recipe share its jobs -----------------------------

    def claim_job(self, key: str, owner: str, lease_s: float = CLAIM_LEASE_S) -> Optional[str]:
        """Claim job `key` for `owner` until `lease_s` from now. None when the claim is the caller's
        (new, renewed, or taken over from a claim whose lease ran out); otherwise who holds it, in
        words. One transaction that holds the row, so of two runners claiming at once one wins."""
        now = _now()
        row = {"key": str(key), "owner": str(owner), "host": socket.gethostname(), "pid": os.getpid(),
               "claimed_at": now, "lease_until": now + timedelta(seconds=float(lease_s))}
        with self._write() as conn:
            _insert_once(conn, CLAIMS, [row], select(CLAIMS.c.key).where(CLAIMS.c.key == row["key"]), ("key",))
            held = conn.execute(select(CLAIMS).where(CLAIMS.c.key == row["key"]).with_for_update()).first()
            if held.owner != row["owner"] and _aware(held.lease_until) > now:
                return f"{held.host} pid {held.pid} (lease until {_aware(held.lease_until):%H:%M:%S} UTC)"
            values = {k: v for k, v in row.items() if k != "key" and not (k == "claimed_at" and held.owner == owner)}
            conn.execute(update(CLAIMS).where(CLAIMS.c.key == row["key"]).values(**values))
        return None

    def renew_claims(self, keys: Iterable[str], owner: str, lease_s: float = CLAIM_LEASE_S) -> int:
        """Push the leases of `owner`'s claims on `keys` forward; returns how many it still held."""
        until = _now() + timedelta(seconds=float(lease_s))
        with self._write() as conn:
            return int(conn.execute(update(CLAIMS).where(CLAIMS.c.key.in_([str(k) for k in keys]),
                                                         CLAIMS.c.owner == str(owner))
                                    .values(lease_until=until)).rowcount)

    def release_claims(self, keys: Iterable[str], owner: str) -> None:
        """Drop `owner`'s claims on `keys` (another owner's claims are left alone)."""
        with self._write() as conn:
            conn.execute(delete(CLAIMS).where(CLAIMS.c.key.in_([str(k) for k in keys]), CLAIMS.c.owner == str(owner)))


def _reopen(url, flush_rows, flush_seconds, abandoned_after_s=None, read_only=False) -> Store:
    return Store(url, flush_rows=flush_rows, flush_seconds=flush_seconds,
                 abandoned_after_s=abandoned_after_s, read_only=read_only)


class ActiveRun:
    """A running run: logs metrics, records artifacts and datasets, and records its end.

    Used as a context manager (see `Store.run`) it ends as completed on normal exit,
    failed (with "Type: message") on an exception, or interrupted on KeyboardInterrupt;
    the exception is re-raised. One thread at a time may log, others may heartbeat.
    From creation to its end a daemon thread renews the heartbeat every HEARTBEAT_EVERY_S, so a
    live run never reads as abandoned however long it goes without logging.
    """

    def __init__(self, store: Store, run_id: int, config: dict):
        self.store = store
        self.id = run_id
        self._config = config
        self._buffer: List[dict] = []
        self._lock = threading.Lock()
        self._last_flush = time.monotonic()
        self._last_heartbeat = time.monotonic()
        self._away_since, self._backoff, self._next_try = None, 0.0, 0.0  # the store's outage, if it is away
        self._pid = os.getpid()
        self.status = "running"
        _UNFINISHED[id(self)] = self
        store._open_runs.add(self)
        self._beating = threading.Event()
        self._beater = threading.Thread(target=_beat, args=(weakref.ref(self), self._beating,
                                                            HEARTBEAT_EVERY_S),
                                        name=f"tarp-heartbeat-run-{run_id}", daemon=True)
        self._beater.start()

    def __repr__(self) -> str:
        return f"ActiveRun(id={self.id}, status={self.status!r})"

    @property
    def config(self) -> dict:
        return dict(self._config)

    def record(self) -> RunRecord:
        return self.store.get_run(self.id)

    # ---- metrics and liveness -------------------------------------------------------------

    def log(self, step: int, values: Mapping[str, float]) -> None:
        """Buffer one step's metrics; ValueError for a non-finite or non-numeric value."""
        self._check_running()
        step = _as_step(step)
        wall_time = _now().timestamp()  # the clock of the run's start and end times
        rows = [{"run_id": self.id, "step": step, "key": _as_key(key), "value": _as_value(key, value),
                 "wall_time": wall_time} for key, value in values.items()]
        with self._lock:
            self._buffer.extend(rows)
            due = (len(self._buffer) >= self.store.flush_rows
                   or time.monotonic() - self._last_flush >= self.store.flush_seconds)
        beat = time.monotonic() - self._last_heartbeat >= HEARTBEAT_EVERY_S
        if (due or beat) and time.monotonic() >= self._next_try:
            self._flush(heartbeat=beat, wait=False)

    def flush(self) -> None:
        """Write buffered metrics now."""
        self._flush(heartbeat=False)

    def heartbeat(self) -> None:
        """Record that the run is alive now (buffered metrics are written with it)."""
        self._check_running()
        self._flush(heartbeat=True)

    def _flush(self, heartbeat: bool, then=None, wait: bool = True) -> None:
        """Write buffered rows (and a heartbeat, and `then(conn)`) in one transaction. While the store is
        away the rows stay buffered: with `wait` (an explicit flush, the run's end) the write is retried
        with backoff for up to STORE_OUTAGE_S; without (a `log`), it is tried again at the next log after
        a backoff, and the run fails only once the store has been away for STORE_OUTAGE_S."""
        with self._lock:
            rows, self._buffer = self._buffer, []
        if not rows and not heartbeat and then is None:
            return

        def write():
            with self.store._write() as conn:
                self._write_rows(conn, rows, heartbeat)
                if then is not None:
                    then(conn)

        try:
            _retrying(write) if wait else write()
        except BaseException as err:
            with self._lock:  # keep them for the next try (e.g. the final flush)
                self._buffer[:0] = rows
            if wait or not isinstance(err, Exception) or not _transient(err):
                raise
            now = time.monotonic()
            self._away_since = self._away_since or now
            if now - self._away_since >= STORE_OUTAGE_S:
                raise
            self._backoff = min(2 * self._backoff, RETRY_MAX_S) if self._backoff else RETRY_FIRST_S
            self._next_try = now + self._backoff
            return
        self._last_flush = time.monotonic()
        self._away_since, self._backoff, self._next_try = None, 0.0, 0.0

    def _write_rows(self, conn, rows, heartbeat):
        if rows:
            conn.execute(insert(METRICS), rows)
        if heartbeat:
            conn.execute(update(RUNS).where(RUNS.c.id == self.id).values(heartbeat_at=_now()))
            self._last_heartbeat = time.monotonic()

    def truncate_metrics(self, after_step: int) -> int:
        """Delete this run's metric rows with step > `after_step` (buffered ones included) and
        return how many stored rows went. A resumed run calls it with the step of the checkpoint it
        continues from, so that the rows it logs again replace, not duplicate, those its killed
        process wrote after that checkpoint, and its rows end equal to an uninterrupted run's.
        Rows at `after_step` itself are kept. Buffered rows at or before it are written first, in
        the same transaction."""
        self._check_running()
        after = _as_step(after_step)
        with self._lock:
            self._buffer = [row for row in self._buffer if row["step"] <= after]
        deleted = []
        self._flush(heartbeat=False, then=lambda conn: deleted.append(conn.execute(
            delete(METRICS).where(METRICS.c.run_id == self.id, METRICS.c.step > after)).rowcount))
        return int(deleted[0])

    def _beat_only(self) -> bool:
        """The background heartbeat: renew heartbeat_at while the row is still this process's
        running run; False once it is not (ended, or resumed by another process)."""
        with self.store._write() as conn:
            result = conn.execute(update(RUNS).where(
                RUNS.c.id == self.id, RUNS.c.status == "running",
                or_(RUNS.c.pid.is_(None), RUNS.c.pid == self._pid),
                or_(RUNS.c.host.is_(None), RUNS.c.host == socket.gethostname()),
            ).values(heartbeat_at=_now()))
        return result.rowcount == 1

    def _stop_heartbeat(self) -> None:
        self._beating.set()

    # ---- what the run produced and used ---------------------------------------------------

    def set_checkpoint(self, path) -> None:
        def write():
            with self.store._write() as conn:
                conn.execute(update(RUNS).where(RUNS.c.id == self.id)
                             .values(checkpoint_path=str(Path(path).expanduser().resolve())))

        _retrying(write)

    def add_artifact(self, kind: str, path) -> int:
        if not kind or not isinstance(kind, str):
            raise ValueError(f"artifact kind must be a non-empty string, got {kind!r}")
        def write():
            with self.store._write() as conn:
                return int(conn.execute(insert(ARTIFACTS).values(
                    run_id=self.id, kind=kind, path=str(Path(path).expanduser().resolve()),
                    created_at=_now())).inserted_primary_key[0])

        return _retrying(write)

    def use_dataset(self, dataset_id: int) -> None:
        """Record that this run reads the dataset (once, however often it is called)."""
        dataset_id = int(dataset_id)
        with self.store._write() as conn:
            if conn.execute(select(DATASETS.c.id).where(DATASETS.c.id == dataset_id)).first() is None:
                raise BadInput(f"no dataset with id {dataset_id} in {self.store.display_url}")
            _insert_once(conn, RUN_DATASETS, [{"run_id": self.id, "dataset_id": dataset_id}],
                         select(RUN_DATASETS).where(RUN_DATASETS.c.run_id == self.id), ("run_id", "dataset_id"))
            _store_key(conn, self.id)

    def update_config(self, values: Mapping) -> None:
        """Merge these keys into the run's stored config."""
        values = normalize_config(values)
        with self.store._write() as conn:
            stored = conn.execute(select(RUNS.c.config).where(RUNS.c.id == self.id)
                                  .with_for_update()).scalar_one()
            merged = {**(stored or {}), **values}
            conn.execute(update(RUNS).where(RUNS.c.id == self.id).values(config=merged))
            _store_key(conn, self.id)
        self._config = merged

    # ---- the end --------------------------------------------------------------------------

    def finish(self, status: str = "completed", error: Optional[str] = None) -> None:
        """Flush metrics and record the final status (completed, failed or interrupted)."""
        if status not in FINAL_STATUSES:
            raise unknown("final run status", status, FINAL_STATUSES)
        self._check_running()
        now = _now()
        self._flush(heartbeat=False, then=lambda conn: conn.execute(
            update(RUNS).where(RUNS.c.id == self.id).values(
                status=status, error=error, ended_at=now, heartbeat_at=now)))
        self.status = status
        self._stop_heartbeat()
        _UNFINISHED.pop(id(self), None)

    def __enter__(self) -> "ActiveRun":
        return self

    def __exit__(self, exc_type, exc, _tb) -> bool:
        if self.status != "running":  # finished explicitly inside the block
            return False
        if exc_type is None:
            self.finish("completed")
            return False
        if issubclass(exc_type, Exception):
            status, error = "failed", f"{exc_type.__name__}: {exc}"
        else:  # KeyboardInterrupt, SystemExit
            status, error = "interrupted", exc_type.__name__
        try:
            self.finish(status, error)
        except Exception as store_error:  # never hide the run's own exception behind ours
            exc.add_note(f"tarp could not record run {self.id} as {status}: {store_error}")
        return False

    def _check_running(self):
        if self.status != "running":
            raise RuntimeError(f"run {self.id} already ended as {self.status}")


def _beat(ref, stop: threading.Event, every_s: float) -> None:
    """Body of a run's heartbeat thread: beat every `every_s` until `stop`, the run's end, or the
    handle's garbage collection. Errors (a store briefly unreachable) are retried at the next beat."""
    pid = os.getpid()
    while not stop.wait(every_s):
        run = ref()
        if run is None or run.status != "running" or os.getpid() != pid:
            return
        try:
            if not run._beat_only():
                return
        except Exception:  # noqa: BLE001 - a missed beat is retried; the run itself reports errors
            pass
        del run


# Runs started in this process and not yet finished. If the interpreter exits with some
# (a script that never called finish), they are flushed and recorded as interrupted rather
# than left "running" for ever. (A killed process cannot do this: its heartbeat stops.)
_UNFINISHED: Dict[int, ActiveRun] = {}


@atexit.register
def _finish_abandoned_runs() -> None:
    _EXITING.set()
    for run in list(_UNFINISHED.values()):
        if run._pid != os.getpid() or run.status != "running":
            continue  # inherited through fork: the parent owns it
        try:
            run.finish("interrupted", error="the process exited before the run ended")
        except Exception:  # noqa: BLE001 - the store may be gone at exit; nothing else to do
            pass


# ---- value checks and helpers ------------------------------------------------------------------

def _store_key(conn, run_id) -> None:
    """Set a run's key (tarp_core.store.keys) from its row, its datasets (whenever either changes) and
    the key of the encoder run its config names."""
    row = conn.execute(select(RUNS).where(RUNS.c.id == int(run_id))).one()
    dataset_ids = conn.execute(select(RUN_DATASETS.c.dataset_id)
                               .where(RUN_DATASETS.c.run_id == int(run_id))).scalars().all()
    identities, encoder_key = _key_inputs(conn, row.kind, row.config, dataset_ids)
    key = run_key(row.kind, row.method, row.suite, row.task, row.seed, row.config, identities, encoder_key)
    conn.execute(update(RUNS).where(RUNS.c.id == int(run_id)).values(key=key))


def _key_inputs(conn, kind: str, config, dataset_ids) -> Tuple[List[str], Optional[str]]:
    """What a run's datasets and its encoder run stand as in its key (tarp_core.store.keys): each dataset's
    data_identity (its collect run's key, else its checksum), and the key of the run config names."""
    collection = RUNS.alias("collection")
    data = conn.execute(select(DATASETS.c.checksum, collection.c.key)
                        .select_from(DATASETS.outerjoin(collection, collection.c.id == DATASETS.c.collect_run_id))
                        .where(DATASETS.c.id.in_([int(i) for i in dataset_ids]))).all() if dataset_ids else []
    named = encoder_run(kind, config)
    encoder_key = None if named is None else conn.execute(select(RUNS.c.key).where(RUNS.c.id == named)).scalar()
    return [data_identity(checksum, collect_key) for checksum, collect_key in data], encoder_key


def _conflict_insert(conn, table):
    """INSERT ... ON CONFLICT for this connection's database (SQLite, PostgreSQL), else None."""
    name = conn.dialect.name
    if name == "postgresql":
        from sqlalchemy.dialects.postgresql import insert as dialect_insert
    elif name == "sqlite":
        from sqlalchemy.dialects.sqlite import insert as dialect_insert
    else:
        return None
    return dialect_insert(table)


def _aware(moment: datetime) -> datetime:
    """A stored timestamp as an aware UTC datetime (SQLite gives them back naive)."""
    return moment if moment.tzinfo is not None else moment.replace(tzinfo=timezone.utc)


def _insert_once(conn, table, rows, existing_query, key_columns) -> None:
    """Insert the rows whose primary key is not there yet. With ON CONFLICT DO NOTHING where the
    database has it, so that two processes adding the same row at once both succeed (PostgreSQL's
    read committed transactions would otherwise let both see it missing and one fail)."""
    if not rows:
        return
    statement = _conflict_insert(conn, table)
    if statement is not None:
        conn.execute(statement.on_conflict_do_nothing(), rows)
        return
    have = {tuple(getattr(r, c) for c in key_columns) for r in conn.execute(existing_query)}
    rows = [row for row in rows if tuple(row[c] for c in key_columns) not in have]
    if rows:
        conn.execute(insert(table), rows)

def _as_step(step) -> int:
    if isinstance(step, (bool, np.bool_)):
        raise ValueError(f"metric step must be an integer, got {step!r}")
    try:
        as_int = int(step)
    except (TypeError, ValueError):
        raise ValueError(f"metric step must be an integer, got {step!r}") from None
    if as_int != step:
        raise ValueError(f"metric step must be an integer, got {step!r}")
    return as_int


def _as_key(key) -> str:
    if not isinstance(key, str) or not key or len(key) > MAX_KEY_LENGTH:
        raise ValueError(f"metric key must be a non-empty string of at most {MAX_KEY_LENGTH} "
                         f"characters, got {key!r}")
    return key


def _as_value(key, value) -> float:
    try:
        number = float(value)  # numbers, numpy scalars, 0-d arrays and tensors
    except (TypeError, ValueError):
        raise ValueError(f"metric {key!r} must be a number, got {value!r}") from None
    if not math.isfinite(number):
        raise ValueError(f"metric {key!r} is {number}; only finite values are stored")
    return number


def _json_default(value):
    if isinstance(value, PurePath):
        return str(value)
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (set, frozenset)):
        return sorted(value)
    raise TypeError(f"config value {value!r} of type {type(value).__name__} is not JSON-serialisable")


def normalize_config(config: Mapping) -> dict:
    """The config as it will read back from the database (JSON types, finite numbers)."""
    if not isinstance(config, Mapping):
        raise TypeError(f"config must be a mapping, got {type(config).__name__}")
    try:
        text = json.dumps(dict(config), default=_json_default, allow_nan=False)
    except ValueError as err:
        raise ValueError(f"config holds a non-finite number: {err}") from None
    return json.loads(text)


def _dataset_path(path) -> str:
    return str(Path(path).expanduser().resolve())


@lru_cache(maxsize=1)
def code_version() -> str:
    """tarp's version plus the git commit it runs from, when it runs from a git checkout."""
    import subprocess

    import tarp_core

    version = tarp_core.__version__
    root = Path(tarp_core.__file__).resolve().parents[1]
    if not (root / ".git").exists():
        return version
    try:
        sha = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], check=True,
                             capture_output=True, text=True, timeout=5).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "diff", "--quiet", "HEAD", "--"],
                               capture_output=True, timeout=5).returncode == 1
    except (OSError, subprocess.SubprocessError):
        return version
    if not re.fullmatch(r"[0-9a-f]{4,40}", sha):
        return version
    return f"{version}+g{sha}{'.dirty' if dirty else ''}"
