"""8 processes writing one store at once, on a fresh SQLite file and on a fresh PostgreSQL database:
no "database is locked", and every run, metric row, tag and dataset link is there exactly once.

The processes open the fresh store (and so migrate it) at the same moment, then each writes its
runs with metrics flushed in small batches, heartbeats, tags, and registers and uses one dataset
file that all of them share (the upsert path). benchmarks/store_load.py measures the same load.
"""

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import func, select

from tarp_core.store import Store
from tarp_core.store.sql import METRICS, RUN_DATASETS, RUNS

from postgres_fixtures import postgres_server, postgres_url  # noqa: F401 - fixtures
from store_load_writer import KEYS, value

WRITER = Path(__file__).resolve().parent / "store_load_writer.py"

WRITERS, RUNS_EACH, STEPS = 8, 3, 120


@pytest.fixture(params=["sqlite", "postgresql"])
def url(request, tmp_path):
    return f"sqlite:///{tmp_path}/runs.db" if request.param == "sqlite" else request.getfixturevalue("postgres_url")


def test_eight_processes_write_one_store_at_once(tmp_path, url):
    """8 separate processes open the fresh store together and write at once (no "database is
    locked": a writer that got it would exit 1 with it); then every row is there exactly once."""
    writers = [subprocess.Popen([sys.executable, str(WRITER), url, str(tmp_path), str(w), str(RUNS_EACH), str(STEPS)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for w in range(WRITERS)]
    try:
        deadline = time.monotonic() + 120
        while len(list(tmp_path.glob("ready-*"))) < WRITERS and time.monotonic() < deadline:
            if any(w.poll() not in (None, 0) for w in writers):
                break
            time.sleep(0.01)
        (tmp_path / "go").touch()
        outputs = [w.communicate(timeout=120) for w in writers]
    finally:
        for w in writers:
            if w.poll() is None:
                w.kill()
    problems = [f"writer {i} exit {w.returncode}: {err}" for i, (w, (_, err)) in enumerate(zip(writers, outputs))
                if w.returncode != 0]
    assert problems == [], "\n".join(problems)
    assert sorted(json.loads(out)["worker"] for out, _ in outputs) == list(range(WRITERS))

    with Store(url) as store:
        runs = store.list_runs()
        assert len(runs) == WRITERS * RUNS_EACH and {r.status for r in runs} == {"completed"}
        assert sorted((r.method, r.seed) for r in runs) == sorted(
            (f"w{w}", i) for w in range(WRITERS) for i in range(RUNS_EACH))
        with store._engine.connect() as conn:
            total = conn.execute(select(func.count()).select_from(METRICS)).scalar_one()
            distinct = conn.execute(select(func.count()).select_from(
                select(METRICS.c.run_id, METRICS.c.key, METRICS.c.step).distinct().subquery())).scalar_one()
            links = conn.execute(select(func.count()).select_from(RUN_DATASETS)).scalar_one()
            assert conn.execute(select(func.count()).select_from(RUNS)).scalar_one() == WRITERS * RUNS_EACH
        assert total == distinct == WRITERS * RUNS_EACH * STEPS * len(KEYS)  # none lost, none twice
        for run in runs:
            worker = int(run.method[1:])
            for k, key in enumerate(KEYS):
                steps, values = store.metric_series([run.id], key)[run.id]
                np.testing.assert_array_equal(steps, np.arange(STEPS))
                np.testing.assert_array_equal(values, [value(worker, run.seed, s, k) for s in range(STEPS)])
        (dataset,) = store.list_datasets()
        assert links == WRITERS * RUNS_EACH and len(store.dataset_runs(dataset.id)) == WRITERS * RUNS_EACH
        assert store.tagged_runs("load", "test") == sorted(r.id for r in runs)
        assert all(store.run_tags(r.id)["worker"] == [r.method[1:]] for r in runs)
