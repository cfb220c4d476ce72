"""The experiment store on real SQLite files and a real PostgreSQL server: migrations, runs, metrics,
datasets, tags, liveness and resumption, concurrency.

Every test that takes `url` (or `store`) runs twice, on a fresh SQLite file and on a fresh database of
the session's PostgreSQL server (tests/postgres_fixtures.py; skipped, with the reason, where no server
can be started). Tests of SQLite's own settings take `sqlite_url`.
"""

import importlib.util
import math
import re
import multiprocessing
import os
import pickle
import signal
import sqlite3
import subprocess
import sys
import threading
import time
import uuid
from datetime import datetime, timedelta, timezone

import numpy as np
import pytest
from sqlalchemy import text

import tarp_core
from tarp_core.errors import BadInput
from tarp_core.store import DatasetRecord, MetricRow, RunRecord, Store
from tarp_core.store import engine as store_engine
from tarp_core.store import liveness
from tarp_core.store.models import Base

from postgres_fixtures import postgres_server, postgres_url  # noqa: F401 - fixtures

SCHEMA_DIR = store_engine.schema_dir()


@pytest.fixture
def sqlite_url(tmp_path):
    return f"sqlite:///{tmp_path}/runs.db"


@pytest.fixture(params=["sqlite", "postgresql"])
def url(request, sqlite_url):
    """The same test on a fresh SQLite file and on a fresh PostgreSQL database."""
    return sqlite_url if request.param == "sqlite" else request.getfixturevalue("postgres_url")


@pytest.fixture
def store(url):
    with Store(url) as opened:
        yield opened


@pytest.fixture
def sqlite_store(sqlite_url):
    with Store(sqlite_url) as opened:
        yield opened


def _dataset(store, path, **overrides):
    fields = dict(suite="dmc", task="walk", policy="expert", episodes=2, steps=100, size_bytes=1234,
                  checksum="sha256:00")
    fields.update(overrides)
    return store.register_dataset(path, **fields)


# ---- schema and migrations ---------------------------------------------------------------------

def _describe(conn: sqlite3.Connection) -> dict:
    """Tables -> columns (name, type, not null, pk), indexes (name, columns), foreign keys."""
    tables = [row[0] for row in conn.execute(
        "SELECT name FROM sqlite_master WHERE type='table' AND name NOT LIKE 'sqlite_%' ORDER BY name")]
    described = {}
    for table in tables:
        columns = [(r[1], r[2], r[3], r[5]) for r in conn.execute(f"PRAGMA table_info('{table}')")]
        indexes = sorted((r[1], tuple(c[2] for c in conn.execute(f"PRAGMA index_info('{r[1]}')")), r[2])
                         for r in conn.execute(f"PRAGMA index_list('{table}')"))
        foreign = sorted((r[3], r[2], r[4], r[6]) for r in conn.execute(f"PRAGMA foreign_key_list('{table}')"))
        described[table] = {"columns": columns, "indexes": indexes, "foreign_keys": foreign}
    return described


def test_upgrade_of_empty_db_matches_schema_sql(tmp_path, sqlite_url):
    Store(sqlite_url).close()
    migrated = _describe(sqlite3.connect(tmp_path / "runs.db"))
    reference = sqlite3.connect(":memory:")
    reference.executescript((SCHEMA_DIR / "schema.sql").read_text())
    assert migrated == _describe(reference)
    assert set(migrated) == {"alembic_version", "runs", "metrics", "datasets", "run_datasets", "artifacts",
                             "run_tags", "store_info", "job_claims"}
    assert ("ix_metrics_run_id_key_step", ("run_id", "key", "step"), 0) in migrated["metrics"]["indexes"]


def test_schema_sql_is_regenerated_from_the_migrations():
    spec = importlib.util.spec_from_file_location("dump_schema", SCHEMA_DIR / "dump_schema.py")
    dump_schema = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(dump_schema)
    assert (SCHEMA_DIR / "schema.sql").read_text() == dump_schema.head_ddl(), \
        "schema.sql is stale: run .venv/bin/python runs.db-schema/dump_schema.py"


def test_models_agree_with_the_migrations(url, store):
    from alembic.autogenerate import compare_metadata
    from alembic.runtime.migration import MigrationContext

    engine = store_engine.create_store_engine(url)
    with engine.connect() as conn:
        context = MigrationContext.configure(conn, opts={"compare_type": True})
        assert compare_metadata(context, Base.metadata) == []
    engine.dispose()


def test_fast_head_lookup_agrees_with_alembic():
    from alembic.script import ScriptDirectory

    heads = ScriptDirectory.from_config(store_engine._alembic_config()).get_heads()
    assert store_engine.head_revisions() == tuple(sorted(heads))


def test_opening_an_up_to_date_store_does_not_migrate(url, monkeypatch):
    Store(url).close()
    import alembic.command

    def refuse(*args, **kwargs):
        raise AssertionError("upgrade ran on an up-to-date store")

    monkeypatch.setattr(alembic.command, "upgrade", refuse)
    Store(url).close()


def test_store_written_by_a_newer_tarp_is_refused(url):
    Store(url).close()
    engine = store_engine.create_store_engine(url)
    with engine.begin() as conn:
        conn.execute(text("UPDATE alembic_version SET version_num = '9999_future'"))
    engine.dispose()
    with pytest.raises(BadInput, match="9999_future.*newer tarp"):
        Store(url)


def test_sqlite_settings_wal_busy_timeout_foreign_keys(tmp_path, sqlite_store):
    with sqlite_store._engine.connect() as conn:
        assert conn.execute(text("PRAGMA journal_mode")).scalar() == "wal"
        assert conn.execute(text("PRAGMA busy_timeout")).scalar() == 30000
        assert conn.execute(text("PRAGMA foreign_keys")).scalar() == 1
    assert (tmp_path / "runs.db-wal").exists()


def test_relative_sqlite_url_lands_in_the_working_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with Store("sqlite:///runs.db") as store:
        store.start_run("collect").finish()
    assert (tmp_path / "runs.db").exists()


@pytest.mark.parametrize("bad, message", [
    ("runs.db", "bad store URL 'runs.db'"),
    ("nosuchdb://host/x", "unknown database kind 'nosuchdb'"),
    ("sqlite:////no/such/dir/runs.db", "cannot open store sqlite:////no/such/dir/runs.db"),
])
def test_bad_urls_are_bad_input(bad, message):
    with pytest.raises(BadInput, match=message):
        Store(bad)


def test_postgresql_urls_use_psycopg(postgres_server, postgres_url):
    plain = postgres_url.replace("postgresql+psycopg://", "postgresql://")
    with Store(plain) as store:
        assert store._engine.dialect.driver == "psycopg"
        assert store.display_url.startswith("postgresql+psycopg://tarp:***@127.0.0.1:")
        store.start_run("probe").finish()
    with Store(plain.replace("postgresql://", "postgres://")) as again:
        assert [r.status for r in again.list_runs()] == ["completed"]


def test_unreachable_or_refused_postgresql_is_one_line_of_bad_input(postgres_server, postgres_url):
    database = postgres_url.rsplit("/", 1)[1]
    cases = [(postgres_server.url(database, port=_closed_port()), "Connection refused"),
             (postgres_server.url(database, password="wrong"), "password authentication failed"),
             (postgres_server.url("no_such_database"), 'database "no_such_database" does not exist')]
    for bad, reason in cases:
        with pytest.raises(BadInput) as caught:
            Store(bad)
        message = str(caught.value)
        assert message.startswith("cannot open store postgresql+psycopg://tarp:***@127.0.0.1:"), message
        assert reason in message and "\n" not in message and "wrong" not in message, message


def _closed_port():
    """A port on 127.0.0.1 where nothing listens (a wrong host for the store URL)."""
    from tarp_core.store.local_postgres import free_port

    return free_port()


def test_store_pickles_by_url(store):
    run_id = store.start_run("probe").id
    copy = pickle.loads(pickle.dumps(store))
    assert copy.url == store.url and copy.get_run(run_id).kind == "probe"
    copy.close()


# ---- runs ------------------------------------------------------------------------------------

def test_run_records_its_context_and_completes(store):
    with store.run(kind="pretrain", method="atc", suite="dmc", task=None, seed=3,
                   config={"lr": 1e-4, "tasks": ("stand", "walk")}) as run:
        during = store.get_run(run.id)
        run.heartbeat()
        assert store.get_run(run.id).heartbeat_at >= during.heartbeat_at
    record = store.get_run(run.id)
    assert isinstance(record, RunRecord)
    assert during.status == "running" and during.ended_at is None
    assert (record.kind, record.method, record.suite, record.task, record.seed) == ("pretrain", "atc", "dmc",
                                                                                   None, 3)
    assert record.config == {"lr": 1e-4, "tasks": ["stand", "walk"]}
    assert record.status == "completed" and record.error is None
    assert record.created_at.tzinfo == timezone.utc
    assert record.created_at <= record.started_at <= record.ended_at
    assert record.host and record.code_version.startswith(tarp_core.__version__)


def test_exception_marks_the_run_failed_flushes_metrics_and_reraises(store):
    with pytest.raises(ZeroDivisionError):
        with store.run(kind="transfer", method="scratch", suite="dmc", task="run", seed=0) as run:
            run.log(10, {"eval/return": 5.0})
            1 / 0
    record = store.get_run(run.id)
    assert record.status == "failed"
    assert record.error == "ZeroDivisionError: division by zero"
    assert record.ended_at is not None
    assert store.metrics(run.id) == [MetricRow(10, "eval/return", 5.0, store.metrics(run.id)[0].wall_time)]


def test_keyboard_interrupt_marks_the_run_interrupted(store):
    with pytest.raises(KeyboardInterrupt):
        with store.run(kind="collect", suite="dmc", task="walk") as run:
            run.log(1, {"episodes": 1})
            raise KeyboardInterrupt
    record = store.get_run(run.id)
    assert record.status == "interrupted" and record.ended_at is not None
    assert [row.key for row in store.metrics(run.id)] == ["episodes"]


def test_start_run_and_finish_without_context_manager(store):
    run = store.start_run(kind="expert", method="sac", suite="dmc", task="walk", seed=1)
    run.log(0, {"return": 1.0})
    run.finish(status="failed", error="RuntimeError: diverged")
    record = store.get_run(run.id)
    assert (record.status, record.error) == ("failed", "RuntimeError: diverged")
    assert len(store.metrics(run.id)) == 1
    with pytest.raises(RuntimeError, match="already ended"):
        run.log(1, {"return": 2.0})
    with pytest.raises(RuntimeError, match="already ended"):
        run.finish()


def test_finish_inside_the_block_is_kept(store):
    with store.run(kind="probe") as run:
        run.finish("interrupted", error="stopped early")
    assert store.get_run(run.id).status == "interrupted"


def test_a_run_abandoned_at_exit_is_recorded_interrupted(tmp_path, url):
    script = (f"import sys; sys.path.insert(0, {str(store_engine.schema_dir().parent)!r})\n"
              "from tarp_core.store import Store\n"
              f"run = Store({url!r}).start_run('pretrain')\n"
              "run.log(3, {'loss': 0.5})\n")  # exits without finish()
    subprocess.run([sys.executable, "-c", script], check=True, timeout=60)
    with Store(url) as store:
        (record,) = store.list_runs()
        assert record.status == "interrupted" and "exited before the run ended" in record.error
        assert [(m.step, m.value) for m in store.metrics(record.id)] == [(3, 0.5)]


def test_bad_kind_and_missing_runs_are_bad_input(store):
    with pytest.raises(BadInput, match="unknown run kind 'train'; accepted: collect, expert, pretrain"):
        store.start_run(kind="train")
    with pytest.raises(BadInput, match=rf"^no run with id 7 in {re.escape(store.display_url)}$"):
        store.get_run(7)
    with pytest.raises(BadInput, match="no parent run with id 42"):
        store.start_run(kind="transfer", parent_id=42)
    with pytest.raises(BadInput, match="unknown run status"):
        store.list_runs(status="done")
    with pytest.raises(BadInput, match="unknown final run status"):
        store.start_run("probe").finish("running")


def test_list_runs_filters_and_orders_by_id(store):
    pre = store.start_run("pretrain", method="atc", suite="dmc")
    pre.finish()
    kids = [store.start_run("transfer", method="atc", suite="dmc", task="run", seed=s, parent_id=pre.id)
            for s in range(3)]
    kids[1].finish("failed", "ValueError: x")
    other = store.start_run("transfer", method="scratch", suite="dmc", task="run")
    assert [r.id for r in store.list_runs()] == [pre.id, *[k.id for k in kids], other.id]
    assert [r.id for r in store.list_runs(parent_id=pre.id)] == [k.id for k in kids]
    assert [r.id for r in store.list_runs(kind="transfer", method="atc", status="running")] == \
        [kids[0].id, kids[2].id]
    assert [r.id for r in store.list_runs(ids=[other.id, pre.id])] == [pre.id, other.id]
    assert store.list_runs(suite="metaworld") == []


def test_checkpoint_artifacts_and_config_updates(tmp_path, store):
    with store.run(kind="pretrain", method="tarp-bc", suite="dmc", config={"lr": 1e-4, "steps": 10}) as run:
        run.set_checkpoint(tmp_path / "ckpt" / "last.pt")
        run.add_artifact("checkpoint", tmp_path / "ckpt" / "step_5.pt")
        run.add_artifact("plot", tmp_path / "curve.png")
        run.update_config({"steps": 20, "data.files": [str(tmp_path / "a.h5")]})
    record = store.get_run(run.id)
    assert record.checkpoint_path == str(tmp_path / "ckpt" / "last.pt")
    assert record.config == {"lr": 1e-4, "steps": 20, "data.files": [str(tmp_path / "a.h5")]}
    assert [(a.kind, a.path) for a in store.artifacts(run.id)] == [
        ("checkpoint", str(tmp_path / "ckpt" / "step_5.pt")), ("plot", str(tmp_path / "curve.png"))]
    assert [a.kind for a in store.artifacts(run.id, kind="plot")] == ["plot"]


def test_config_must_be_json_and_finite(store):
    with pytest.raises(ValueError, match="non-finite"):
        store.start_run("probe", config={"lr": float("nan")})
    with pytest.raises(TypeError, match="not JSON-serialisable"):
        store.start_run("probe", config={"f": object()})


def test_a_run_has_the_key_of_what_it_computes_and_is_found_by_it(store, tmp_path):
    from tarp_core.store.keys import run_key

    config = {"lr": 1e-4, "tasks": ["stand", "walk"], "steps": 100}
    failed = store.start_run("transfer", "atc", "dmc", "run", 0, config={**config, "threads": 2})
    failed.finish("failed", "x")
    key = run_key("transfer", None, "dmc", "run", 0, {"steps": 100.0, "tasks": ("stand", "walk"), "lr": 1e-4})
    assert store.get_run(failed.id).key == key  # key order, float, tuple and runtime keys aside
    assert store.find_by_key(key) is None and store.find_by_key(key, ("failed",)).id == failed.id
    done = store.start_run("transfer", "tarp-bc", "dmc", "run", 0, config={**config, "representation": "frozen"})
    done.finish()
    assert store.find_by_key(key).id == done.id  # a derived entry and a transfer's method do not enter it
    assert run_key("transfer", None, "dmc", "run", 1, config) != key
    assert run_key("transfer", None, "dmc", "walk", 0, config) != key
    assert run_key("pretrain", "atc", "dmc", None, 0, config) != run_key("pretrain", "vae", "dmc", None, 0, config)
    # The data it reads enter by checksum: the key follows use_dataset.
    other = store.start_run("pretrain", "atc", "dmc", None, 0, config=config)
    before = store.get_run(other.id).key
    other.use_dataset(_dataset(store, tmp_path / "a.h5", checksum="sha256:aa"))
    assert store.get_run(other.id).key == run_key("pretrain", "atc", "dmc", None, 0, config, ["sha256:aa"]) != before
    with pytest.raises(BadInput, match="unknown run status"):
        store.find_by_key(key, ("finished",))


def test_tags_label_runs_once_and_find_them(store):
    a = store.start_run("pretrain", "atc", "dmc", None, 0, config={})
    b = store.start_run("pretrain", "vae", "dmc", None, 0, config={})
    store.tag_run(a.id, {"recipe": "probing-dmc"})
    store.tag_run(a.id, {"recipe": "probing-dmc", "data-quality-dmc/data": "random"})
    store.tag_run(a.id, {"recipe": "data-quality-dmc"})
    store.tag_run(b.id, {"recipe": "data-quality-dmc"})
    assert store.run_tags(a.id) == {"data-quality-dmc/data": ["random"], "recipe": ["data-quality-dmc", "probing-dmc"]}
    assert store.tagged_runs("recipe", "data-quality-dmc") == [a.id, b.id]
    assert store.tagged_runs("recipe", "probing-dmc") == [a.id]
    assert store.tagged_runs("recipe") == [a.id, b.id]
    assert store.run_tags(12345) == {}
    with pytest.raises(BadInput, match="no run with id 999"):
        store.tag_run(999, {"recipe": "x"})


# ---- metrics ---------------------------------------------------------------------------------

def test_metrics_round_trip_sorted_by_step(store):
    with store.run(kind="transfer", method="oracle", suite="dmc", task="run") as run:
        for step in (30, 10, 20):  # out of order on purpose
            run.log(step, {"eval/return": step * 1.5, "loss": np.float32(0.25)})
        run.log(np.int64(40), {"eval/return": 60.0})
    assert store.metric_keys(run.id) == ["eval/return", "loss"]
    rows = store.metrics(run.id, key="eval/return")
    assert [(r.step, r.value) for r in rows] == [(10, 15.0), (20, 30.0), (30, 45.0), (40, 60.0)]
    assert all(r.wall_time > 1e9 for r in rows)
    assert len(store.metrics(run.id)) == 7
    other = store.start_run("transfer", method="scratch")
    series = store.metric_series([run.id, other.id], "eval/return")
    steps, values = series[run.id]
    assert steps.dtype == np.int64 and values.dtype == np.float64
    np.testing.assert_array_equal(steps, [10, 20, 30, 40])
    np.testing.assert_allclose(values, [15.0, 30.0, 45.0, 60.0])
    assert series[other.id][0].size == 0
    last = store.last_metrics(run.id)
    assert (last["eval/return"].step, last["eval/return"].value) == (40, 60.0)
    assert (last["loss"].step, last["loss"].value) == (30, 0.25)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -math.inf, "high", None])
def test_non_finite_or_non_numeric_metrics_are_refused(store, bad):
    run = store.start_run("pretrain")
    with pytest.raises(ValueError):
        run.log(1, {"ok": 1.0, "bad": bad})
    run.finish()
    assert store.metrics(run.id) == []  # nothing of the refused call was kept


def test_metrics_are_flushed_in_batches(url):
    writer, reader = Store(url, flush_rows=5, flush_seconds=3600), Store(url)
    run = writer.start_run("pretrain")
    for step in range(4):
        run.log(step, {"loss": 1.0})
    assert reader.metrics(run.id) == []  # still buffered
    run.log(4, {"loss": 1.0})
    assert len(reader.metrics(run.id)) == 5  # the fifth row filled the batch
    run.log(5, {"loss": 1.0})
    run.finish()
    assert len(reader.metrics(run.id)) == 6
    writer.close(), reader.close()


# ---- datasets --------------------------------------------------------------------------------

def test_register_dataset_upserts_on_absolute_path(tmp_path, store, monkeypatch):
    monkeypatch.chdir(tmp_path)
    collect = store.start_run("collect", suite="dmc", task="walk")
    first = _dataset(store, "walk.h5", collect_run_id=collect.id)
    again = _dataset(store, tmp_path / "walk.h5", episodes=4, steps=200, checksum="sha256:11")
    assert again == first
    record = store.get_dataset(first)
    assert isinstance(record, DatasetRecord)
    assert record.path == str(tmp_path / "walk.h5")
    assert (record.episodes, record.steps, record.checksum) == (4, 200, "sha256:11")
    assert record.collect_run_id == collect.id  # kept when re-registered without one
    assert store.get_dataset(tmp_path / "walk.h5") == store.get_dataset(str(first)) == record
    assert store.get_dataset("walk.h5") == record
    assert store.get_dataset(999) is None and store.get_dataset(tmp_path / "nope.h5") is None


def test_datasets_used_by_runs(tmp_path, store):
    walk = _dataset(store, tmp_path / "walk.h5")
    stand = _dataset(store, tmp_path / "stand.h5", task="stand", supervision="demonstrations")
    _dataset(store, tmp_path / "pick.h5", suite="metaworld", task="pick-place")
    assert [d.task for d in store.list_datasets(suite="dmc")] == ["walk", "stand"]
    assert [d.id for d in store.list_datasets(task="stand")] == [stand]
    with store.run(kind="pretrain", method="tarp-bc", suite="dmc") as run:
        run.use_dataset(walk)
        run.use_dataset(stand)
        run.use_dataset(walk)  # recorded once
        with pytest.raises(BadInput, match="no dataset with id 999"):
            run.use_dataset(999)
    assert [d.id for d in store.run_datasets(run.id)] == [walk, stand]
    assert store.get_dataset(stand).supervision == "demonstrations"
    assert [r.id for r in store.dataset_runs(walk)] == [run.id]


def test_register_dataset_validates(tmp_path, store):
    with pytest.raises(BadInput, match="unknown supervision 'labels'"):
        _dataset(store, tmp_path / "a.h5", supervision="labels")
    with pytest.raises(BadInput, match="no collect run with id 5"):
        _dataset(store, tmp_path / "a.h5", collect_run_id=5)
    assert store.list_datasets() == []


# ---- several processes at once -----------------------------------------------------------------

def _write_metrics(url, barrier, worker, runs, steps):
    barrier.wait()  # both processes open the fresh database (and migrate it) at the same moment
    store = Store(url, flush_rows=25)
    for index in range(runs):
        with store.run(kind="transfer", method=f"worker{worker}", suite="dmc", task="run", seed=index) as run:
            for step in range(steps):
                run.log(step, {"loss": float(step), "eval/return": worker * 1000.0 + step})
                if step % 50 == 0:
                    run.heartbeat()
    store.close()


def test_two_processes_write_one_sqlite_file_at_once(url):
    context = multiprocessing.get_context("spawn")
    barrier = context.Barrier(2)
    workers = [context.Process(target=_write_metrics, args=(url, barrier, w, 2, 300)) for w in range(2)]
    for process in workers:
        process.start()
    for process in workers:
        process.join(timeout=60)
    assert [p.exitcode for p in workers] == [0, 0]
    store = Store(url)
    runs = store.list_runs()
    assert len(runs) == 4 and {r.status for r in runs} == {"completed"}
    for run in runs:
        worker = int(run.method[-1])
        steps, values = store.metric_series([run.id], "eval/return")[run.id]
        np.testing.assert_array_equal(steps, np.arange(300))
        np.testing.assert_array_equal(values, worker * 1000.0 + np.arange(300))
        assert len(store.metrics(run.id)) == 600
    store.close()


def _log_in_forked_child(store):
    with store.run(kind="probe", method="child") as run:
        run.log(0, {"acc": 1.0})


def test_a_store_opened_before_fork_works_in_the_child_and_the_parent(store):
    parent = store.start_run("probe", method="parent")
    parent.log(0, {"acc": 0.5})
    parent.flush()  # the pool now holds a connection the child inherits
    child = multiprocessing.get_context("fork").Process(target=_log_in_forked_child, args=(store,))
    child.start()
    child.join(timeout=60)
    assert child.exitcode == 0
    parent.log(1, {"acc": 0.75})
    parent.finish()
    assert {r.method: r.status for r in store.list_runs()} == {"parent": "completed", "child": "completed"}
    assert [m.value for m in store.metrics(parent.id)] == [0.5, 0.75]
    if store._engine.dialect.name == "sqlite":
        with store._engine.connect() as conn:
            assert conn.execute(text("PRAGMA integrity_check")).scalar() == "ok"


# ---- store identity ----------------------------------------------------------------------------

def test_store_uid_is_made_once_per_database(tmp_path, url):
    with Store(url) as first:
        uid = first.uid
    assert str(uuid.UUID(uid)) == uid
    with Store(url) as again:
        assert again.uid == uid
    with Store(f"sqlite:///{tmp_path}/other.db") as other:
        assert other.uid != uid


def test_upgrading_a_0002_store_gives_it_a_uid_and_keeps_its_runs(tmp_path, url):
    from alembic import command

    engine = store_engine.create_store_engine(url)
    with engine.begin() as conn:
        command.upgrade(store_engine._alembic_config(conn), "0002")
        conn.execute(text("INSERT INTO runs (kind, config, status, created_at) "
                          "VALUES ('probe', '{}', 'completed', '2026-01-01 00:00:00.000000')"))
    engine.dispose()
    with Store(url) as store:
        assert str(uuid.UUID(store.uid)) == store.uid
        (old,) = store.list_runs()
        assert (old.kind, old.status, old.pid) == ("probe", "completed", None)
        assert store.start_run("probe").record().pid == os.getpid()


def test_downgrading_0003_keeps_runs_and_their_metrics(url):
    from alembic import command

    with Store(url) as store:
        with store.run("pretrain") as run:
            run.log(1, {"loss": 0.5})
    engine = store_engine.create_store_engine(url)
    with engine.begin() as conn:
        command.downgrade(store_engine._alembic_config(conn), "0002")
    with engine.connect() as conn:
        assert conn.execute(text("SELECT count(*) FROM metrics")).scalar_one() == 1
        assert conn.execute(text("SELECT status FROM runs")).scalars().all() == ["completed"]
    engine.dispose()
    with Store(url) as store:  # and up again
        assert [m.value for m in store.metrics(run.id)] == [0.5] and store.uid


# ---- liveness and resumption --------------------------------------------------------------------

_KILLED_CHILD = """
import sys, time
sys.path.insert(0, {root!r})
from tarp_core.store import Store
run = Store({url!r}).start_run("transfer", method="scratch", suite="dmc", task="run", seed=0,
                               config={{"steps": 100}})
for step in range(5):
    run.log(step * 10, {{"eval/return": float(step)}})
run.flush()
print(run.id, flush=True)
time.sleep(120)
"""


def _start_and_sigkill(url) -> int:
    """A run started in a child process that is then killed with SIGKILL (no atexit, no finish)."""
    child = subprocess.Popen([sys.executable, "-c", _KILLED_CHILD.format(root=str(SCHEMA_DIR.parent), url=url)],
                             stdout=subprocess.PIPE, text=True)
    try:
        run_id = int(child.stdout.readline())
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=30)
    assert child.returncode == -signal.SIGKILL
    return run_id


def test_a_sigkilled_run_reads_abandoned_then_resumes_and_completes(url):
    run_id = _start_and_sigkill(url)
    with Store(url, abandoned_after_s=1.0) as store:
        killed = store.get_run(run_id)
        if killed.status == "running":  # its last heartbeat is younger than the threshold: wait
            time.sleep(max(0.0, 1.05 - (datetime.now(timezone.utc) - killed.heartbeat_at).total_seconds()))
        assert store.get_run(run_id).status == "abandoned"
        assert [r.id for r in store.list_runs(status="abandoned")] == [run_id]
        assert store.list_runs(status="running") == []
        assert store.get_run(run_id).duration_s is not None

        resumed = store.resume_run(run_id)
        record = store.get_run(run_id)
        assert (record.status, record.error, record.ended_at, record.pid) == ("running", None, None, os.getpid())
        assert record.started_at == killed.started_at and record.heartbeat_at > killed.heartbeat_at
        assert resumed.id == run_id and resumed.config == {"steps": 100}
        assert [r.id for r in store.list_runs(status="running")] == [run_id]
        with pytest.raises(BadInput, match=rf"^run {run_id} is running and cannot be resumed"):
            store.resume_run(run_id)  # its new process is alive

        assert resumed.truncate_metrics(20) == 2  # back to the checkpoint at step 20
        resumed.log(30, {"eval/return": 3.5})
        resumed.finish()
        record = store.get_run(run_id)
        assert record.status == "completed" and record.ended_at is not None
        assert [(m.step, m.value) for m in store.metrics(run_id)] == [(0, 0.0), (10, 1.0), (20, 2.0), (30, 3.5)]
        with pytest.raises(BadInput, match=rf"^run {run_id} is completed and cannot be resumed: it is done"):
            store.resume_run(run_id)


def test_resume_an_interrupted_or_failed_run_merges_config(store):
    interrupted = store.start_run("pretrain", method="atc", config={"steps": 10, "lr": 1e-4})
    interrupted.finish("interrupted", "KeyboardInterrupt")
    failed = store.start_run("pretrain", method="vae")
    failed.finish("failed", "RuntimeError: diverged")
    again = store.resume_run(interrupted.id, config={"steps": 20})
    assert again.config == {"steps": 20, "lr": 1e-4}
    assert store.get_run(interrupted.id).config == {"steps": 20, "lr": 1e-4}
    with again:
        again.log(1, {"loss": 0.5})
    assert store.get_run(interrupted.id).status == "completed"
    with store.resume_run(failed.id):
        assert (store.get_run(failed.id).status, store.get_run(failed.id).error) == ("running", None)
    assert store.get_run(failed.id).status == "completed"
    with pytest.raises(BadInput, match="^no run with id 999 in "):
        store.resume_run(999)


def test_a_live_run_is_not_abandoned_and_cannot_be_resumed(store):
    live = store.start_run("transfer", method="atc")
    assert store.get_run(live.id).status == "running"
    with pytest.raises(BadInput, match=rf"^run {live.id} is running and cannot be resumed: its process is alive"):
        store.resume_run(live.id)
    live.finish()


def test_the_heartbeat_thread_keeps_a_quiet_run_alive(url, monkeypatch):
    monkeypatch.setattr(liveness, "HEARTBEAT_EVERY_S", 0.05)
    with Store(url, abandoned_after_s=0.5) as store:
        run = store.start_run("pretrain")  # logs nothing
        first = store.get_run(run.id).heartbeat_at
        time.sleep(0.8)
        record = store.get_run(run.id)
        assert record.status == "running" and record.heartbeat_at > first + timedelta(seconds=0.3)
        run.finish()
        ended = store.get_run(run.id)
        time.sleep(0.2)
        assert store.get_run(run.id).heartbeat_at == ended.heartbeat_at == ended.ended_at
        assert not run._beater.is_alive()


def test_truncate_metrics_drops_stored_and_buffered_rows_after_a_step(url):
    with Store(url, flush_rows=4, flush_seconds=3600) as store:
        run = store.start_run("transfer")
        for step in range(10):  # 8 rows flushed in two batches, 2 still buffered
            run.log(step, {"loss": float(step)})
        other = store.start_run("transfer")
        other.log(7, {"loss": 1.0})
        other.finish()
        assert run.truncate_metrics(5) == 2  # steps 6 and 7 were stored; 8 and 9 were buffered
        run.log(6, {"loss": 60.0})
        run.finish()
        assert [(m.step, m.value) for m in store.metrics(run.id)] == [(s, float(s)) for s in range(6)] + [(6, 60.0)]
        assert len(store.metrics(other.id)) == 1
        with pytest.raises(RuntimeError, match="already ended"):
            run.truncate_metrics(0)


def test_of_two_processes_resuming_one_run_at_once_one_wins(url):
    from concurrent.futures import ThreadPoolExecutor

    with Store(url) as store:
        run = store.start_run("transfer")
        run.finish("interrupted")
    stores = [Store(url) for _ in range(2)]  # two stores: two connections, as two processes have
    barrier = threading.Barrier(2)

    def resume(store):
        barrier.wait()
        try:
            return store.resume_run(run.id)
        except BadInput as err:
            return str(err)

    with ThreadPoolExecutor(2) as pool:
        outcomes = list(pool.map(resume, stores))
    won = [o for o in outcomes if not isinstance(o, str)]
    lost = [o for o in outcomes if isinstance(o, str)]
    assert len(won) == 1 and len(lost) == 1, outcomes
    assert lost[0].startswith(f"run {run.id} is running and cannot be resumed")
    won[0].finish()
    for store in stores:
        store.close()


def test_a_process_whose_store_is_gone_exits_at_once_not_after_the_outage_wait(tmp_path):
    """At exit the unfinished runs are recorded once, best effort: a store that is away then (a test's server
    stopped, a file gone) must not hold the process for STORE_OUTAGE_S per run (it held CI for minutes)."""
    import subprocess
    import sys

    script = (
        "import os, sys\n"
        "from tarp_core.store import Store\n"
        "path = sys.argv[1]\n"
        "store = Store(f'sqlite:///{path}')\n"
        "for seed in range(3):\n"
        "    store.start_run('collect', method='expert', suite='dmc', task='walk', seed=seed).log(0, {'x': 1.0})\n"
        "store._engine.dispose()\n"
        "for suffix in ('', '-wal', '-shm'):\n"
        "    if os.path.exists(path + suffix):\n"
        "        os.remove(path + suffix)\n"
        "os.mkdir(path)  # no database can be opened there any more\n")
    from pathlib import Path

    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]), TARP_STORE_OUTAGE_S="300")
    done = subprocess.run([sys.executable, "-c", script, str(tmp_path / "runs.db")], env=env, capture_output=True,
                          text=True, timeout=90)
    assert done.returncode == 0, done.stderr
