"""`tarp runs backup`: a consistent copy of an SQLite store, taken while a run writes to it."""

import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from tarp_core.errors import BadInput
from tarp_core.store import Store
from tarp_core.store.backup import backup_sqlite_store

REPO = Path(__file__).resolve().parents[1]


def run_tarp(cwd, *args):
    env = {key: value for key, value in os.environ.items() if key != "TARP_DB"}
    env["PYTHONPATH"] = str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")
    return subprocess.run([sys.executable, "-m", "tarp_cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=120)


def filled_store(path):
    with Store(f"sqlite:///{path}") as store:
        with store.run(kind="transfer", method="tarp-bc", suite="dmc", task="run", seed=0) as run:
            for step in range(0, 5000, 100):
                run.log(step, {"eval/return": step / 100})
        return run.id


def test_the_copy_holds_every_finished_row_while_another_run_writes(tmp_path):
    done_id = filled_store(tmp_path / "runs.db")
    url = f"sqlite:///{tmp_path / 'runs.db'}"
    writer_store = Store(url, flush_rows=1)
    live = writer_store.start_run("transfer", method="atc", suite="dmc", task="run", seed=1)
    stop = threading.Event()

    def write():
        step = 0
        while not stop.is_set():
            live.log(step, {"eval/return": 1.0})
            step += 1

    thread = threading.Thread(target=write)
    thread.start()
    try:
        copies = [backup_sqlite_store(url, tmp_path / f"copy{i}.db") for i in range(3)]
    finally:
        stop.set()
        thread.join()
    live.finish()
    written = len(writer_store.metrics(live.id))
    for copy in copies:
        with Store(f"sqlite:///{copy}") as back:
            assert [m.step for m in back.metrics(done_id)] == list(range(0, 5000, 100))
            assert back.get_run(done_id).status == "completed"
            steps = [m.step for m in back.metrics(live.id)]
            assert steps == list(range(len(steps))) and len(steps) <= written  # a prefix: consistent
        assert not Path(f"{copy}-wal").exists() and not copy.with_name(copy.name + ".partial").exists()


def test_refuses_what_it_cannot_copy(tmp_path):
    with pytest.raises(BadInput, match="pg_dump"):
        backup_sqlite_store("postgresql://someone@127.0.0.1/nowhere", tmp_path / "x.db")
    with pytest.raises(BadInput, match="no store at"):
        backup_sqlite_store(f"sqlite:///{tmp_path / 'missing.db'}", tmp_path / "x.db")
    filled_store(tmp_path / "runs.db")
    with pytest.raises(BadInput, match="the store itself"):
        backup_sqlite_store(f"sqlite:///{tmp_path / 'runs.db'}", tmp_path / "runs.db", force=True)


def test_cli_backup_then_report_reads_the_copy(tmp_path):
    filled_store(tmp_path / "runs.db")
    db = f"sqlite:///{tmp_path / 'runs.db'}"
    out = run_tarp(tmp_path, "--db", db, "runs", "backup", "shared/study.db", "--json")
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout)
    assert summary["runs"] == 1 and summary["completed"] == 1 and (tmp_path / "shared" / "study.db").is_file()
    again = run_tarp(tmp_path, "--db", db, "runs", "backup", "shared/study.db")
    assert again.returncode == 2 and "already exists" in again.stderr and "Traceback" not in again.stderr
    assert run_tarp(tmp_path, "--db", db, "runs", "backup", "shared/study.db", "--force").returncode == 0
    report = run_tarp(tmp_path, "--db", f"sqlite:///{tmp_path / 'shared' / 'study.db'}", "report", "--json")
    assert report.returncode == 0, report.stderr
    assert "tarp-bc" in report.stdout
