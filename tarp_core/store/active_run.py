"""A running run's handle: it buffers metrics and writes them in batches, renews the run's heartbeat from a
background thread, records what the run produced and used, and records its end. Made by Store.start_run
and Store.resume_run; a run left unfinished at interpreter exit is recorded interrupted.
"""

import atexit
import os
import socket
import threading
import time
import weakref
from pathlib import Path
from typing import Dict, List, Mapping, Optional

from sqlalchemy import delete, insert, or_, select, update

from tarp_core.errors import BadInput, unknown
from tarp_core.store import liveness
from tarp_core.store.records import FINAL_STATUSES, RunRecord
from tarp_core.store.row_keys import store_key
from tarp_core.store.sql import ARTIFACTS, DATASETS, METRICS, RUN_DATASETS, RUNS, insert_once
from tarp_core.store.values import as_key, as_step, as_value, normalize_config


class ActiveRun:
    """A running run: logs metrics, records artifacts and datasets, and records its end.

    Used as a context manager (see `Store.run`) it ends as completed on normal exit,
    failed (with "Type: message") on an exception, or interrupted on KeyboardInterrupt;
    the exception is re-raised. One thread at a time may log, others may heartbeat.
    From creation to its end a daemon thread renews the heartbeat every liveness.HEARTBEAT_EVERY_S, so a
    live run never reads as abandoned however long it goes without logging.
    """

    def __init__(self, store, run_id: int, config: dict):  # store: tarp_core.store.Store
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
                                                            liveness.HEARTBEAT_EVERY_S),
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
        step = as_step(step)
        wall_time = liveness.now().timestamp()  # the clock of the run's start and end times
        rows = [{"run_id": self.id, "step": step, "key": as_key(key), "value": as_value(key, value),
                 "wall_time": wall_time} for key, value in values.items()]
        with self._lock:
            self._buffer.extend(rows)
            due = (len(self._buffer) >= self.store.flush_rows
                   or time.monotonic() - self._last_flush >= self.store.flush_seconds)
        beat = time.monotonic() - self._last_heartbeat >= liveness.HEARTBEAT_EVERY_S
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
        with backoff for up to liveness.STORE_OUTAGE_S; without (a `log`), it is tried again at the next log after
        a backoff, and the run fails only once the store has been away for liveness.STORE_OUTAGE_S."""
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
            liveness.retrying(write) if wait else write()
        except BaseException as err:
            with self._lock:  # keep them for the next try (e.g. the final flush)
                self._buffer[:0] = rows
            if wait or not isinstance(err, Exception) or not liveness.transient(err):
                raise
            now = time.monotonic()
            self._away_since = self._away_since or now
            if now - self._away_since >= liveness.STORE_OUTAGE_S:
                raise
            self._backoff = min(2 * self._backoff, liveness.RETRY_MAX_S) if self._backoff else liveness.RETRY_FIRST_S
            self._next_try = now + self._backoff
            return
        self._last_flush = time.monotonic()
        self._away_since, self._backoff, self._next_try = None, 0.0, 0.0

    def _write_rows(self, conn, rows, heartbeat):
        if rows:
            conn.execute(insert(METRICS), rows)
        if heartbeat:
            conn.execute(update(RUNS).where(RUNS.c.id == self.id).values(heartbeat_at=liveness.now()))
            self._last_heartbeat = time.monotonic()

    def truncate_metrics(self, after_step: int) -> int:
        """Delete this run's metric rows with step > `after_step` (buffered ones included) and
        return how many stored rows went. A resumed run calls it with the step of the checkpoint it
        continues from, so that the rows it logs again replace, not duplicate, those its killed
        process wrote after that checkpoint, and its rows end equal to an uninterrupted run's.
        Rows at `after_step` itself are kept. Buffered rows at or before it are written first, in
        the same transaction."""
        self._check_running()
        after = as_step(after_step)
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
            ).values(heartbeat_at=liveness.now()))
        return result.rowcount == 1

    def _stop_heartbeat(self) -> None:
        self._beating.set()

    # ---- what the run produced and used ---------------------------------------------------

    def set_checkpoint(self, path) -> None:
        def write():
            with self.store._write() as conn:
                conn.execute(update(RUNS).where(RUNS.c.id == self.id)
                             .values(checkpoint_path=str(Path(path).expanduser().resolve())))

        liveness.retrying(write)

    def add_artifact(self, kind: str, path) -> int:
        if not kind or not isinstance(kind, str):
            raise ValueError(f"artifact kind must be a non-empty string, got {kind!r}")
        def write():
            with self.store._write() as conn:
                return int(conn.execute(insert(ARTIFACTS).values(
                    run_id=self.id, kind=kind, path=str(Path(path).expanduser().resolve()),
                    created_at=liveness.now())).inserted_primary_key[0])

        return liveness.retrying(write)

    def use_dataset(self, dataset_id: int) -> None:
        """Record that this run reads the dataset (once, however often it is called)."""
        dataset_id = int(dataset_id)
        with self.store._write() as conn:
            if conn.execute(select(DATASETS.c.id).where(DATASETS.c.id == dataset_id)).first() is None:
                raise BadInput(f"no dataset with id {dataset_id} in {self.store.display_url}")
            insert_once(conn, RUN_DATASETS, [{"run_id": self.id, "dataset_id": dataset_id}],
                         select(RUN_DATASETS).where(RUN_DATASETS.c.run_id == self.id), ("run_id", "dataset_id"))
            store_key(conn, self.id)

    def update_config(self, values: Mapping) -> None:
        """Merge these keys into the run's stored config."""
        values = normalize_config(values)
        with self.store._write() as conn:
            stored = conn.execute(select(RUNS.c.config).where(RUNS.c.id == self.id)
                                  .with_for_update()).scalar_one()
            merged = {**(stored or {}), **values}
            conn.execute(update(RUNS).where(RUNS.c.id == self.id).values(config=merged))
            store_key(conn, self.id)
        self._config = merged

    # ---- the end --------------------------------------------------------------------------

    def finish(self, status: str = "completed", error: Optional[str] = None) -> None:
        """Flush metrics and record the final status (completed, failed or interrupted)."""
        if status not in FINAL_STATUSES:
            raise unknown("final run status", status, FINAL_STATUSES)
        self._check_running()
        now = liveness.now()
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
    liveness.EXITING.set()
    for run in list(_UNFINISHED.values()):
        if run._pid != os.getpid() or run.status != "running":
            continue  # inherited through fork: the parent owns it
        try:
            run.finish("interrupted", error="the process exited before the run ended")
        except Exception:  # noqa: BLE001 - the store may be gone at exit; nothing else to do
            pass
