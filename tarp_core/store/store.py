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
import os
import socket
import weakref
from contextlib import contextmanager
from datetime import datetime, timedelta
from pathlib import Path, PurePath
from typing import Dict, Iterable, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
from sqlalchemy import and_, func, insert, select, update

from tarp_core.errors import BadInput, unknown
from tarp_core.store import liveness
from tarp_core.store.active_run import ActiveRun
from tarp_core.store.engine import (create_store_engine, display_url, head_revisions, migrate, parse_url,
                                   reachable_revisions, write_engine)
from tarp_core.store.job_claims import JobClaims
from tarp_core.store.provenance import code_version
from tarp_core.store.records import (RESUMABLE_STATUSES, RUN_KINDS, RUN_STATUSES, SUPERVISIONS, ArtifactRecord,
                                     DatasetRecord, MetricRow, RunRecord)
from tarp_core.store.row_keys import key_inputs, store_key
from tarp_core.store.sql import (ARTIFACTS, DATASETS, METRICS, RUN_DATASETS, RUN_TAGS, RUNS, STORE_INFO,
                                 conflict_insert, insert_once)
from tarp_core.store.values import dataset_path, normalize_config


class Store(JobClaims):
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
        return liveness.ABANDONED_AFTER_S if self._abandoned_after_s is None else self._abandoned_after_s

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
        now = liveness.now()
        with self._writer.begin() as conn:
            if parent_id is not None:
                self._require_run(conn, parent_id, what="parent run")
            run_id = conn.execute(insert(RUNS).values(
                kind=kind, method=method, suite=suite, task=task,
                seed=None if seed is None else int(seed), config=config, status="running",
                created_at=now, started_at=now, heartbeat_at=now, host=socket.gethostname(),
                pid=os.getpid(), code_version=code_version(), parent_id=parent_id)).inserted_primary_key[0]
            store_key(conn, run_id)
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
        now = liveness.now()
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
            store_key(conn, run_id)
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
            return key_inputs(conn, kind, normalize_config(config), list(dataset_ids))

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
        key = dataset_path(path)
        now = liveness.now()
        with self._writer.begin() as conn:
            if collect_run_id is not None:
                self._require_run(conn, collect_run_id, what="collect run")
            upsert = conflict_insert(conn, DATASETS)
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
            where = DATASETS.c.path == dataset_path(path_or_id)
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
            insert_once(conn, RUN_TAGS, rows, select(RUN_TAGS).where(RUN_TAGS.c.run_id == int(run_id)),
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
        return liveness.now() - timedelta(seconds=self.abandoned_after_s)

    def _record(self, row) -> RunRecord:
        return RunRecord.from_row(row, self._abandoned_before())

    def _require_run(self, conn, run_id, what: str = "run"):
        row = conn.execute(select(RUNS).where(RUNS.c.id == int(run_id))).first()
        if row is None:
            raise BadInput(f"no {what} with id {run_id} in {self.display_url}")
        return row

    def _write(self):
        return self._writer.begin()

def _reopen(url, flush_rows, flush_seconds, abandoned_after_s=None, read_only=False) -> Store:
    return Store(url, flush_rows=flush_rows, flush_seconds=flush_seconds,
                 abandoned_after_s=abandoned_after_s, read_only=read_only)
