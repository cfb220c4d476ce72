"""Reading a store changes nothing in it or beside it (issue 37): report, runs list/show/backup, datasets list and
experiment show open it read-only; no -wal or -shm is left beside a WAL-mode file, an older schema is read from
a migrated copy, and a store the user cannot write is still readable."""

import hashlib
import os
import subprocess
from pathlib import Path

import pytest

from helpers import run_tarp
from tarp_core.store import Store

READERS = [["runs", "list"], ["runs", "show", "1"], ["runs", "list", "--json"], ["datasets", "list"],
           ["report"], ["report", "--plot", "transfer", "--out", "figures"], ["experiment", "show", "walker-study"]]


def a_store(path: Path) -> Path:
    """A WAL-mode store with one completed transfer run and its curve, closed (no -wal left by its writer)."""
    store = Store(f"sqlite:///{path}")
    with store.run(kind="transfer", method="atc", suite="dmc", task="run", seed=0, config={"encoder": "3"}) as run:
        for step in (0, 1000, 2000):
            run.log(step, {"eval/return": float(step) / 10})
    store.close()
    assert open(path, "rb").read(20)[18] == 2  # WAL mode, as every store tarp writes
    return path


def a_store_elsewhere(path: Path) -> Path:
    """a_store(path) made by another process: this one never writes the file (a process that writes a file
    reads it as its writers do, tarp_core.store.engine)."""
    import sys

    from helpers import REPO

    made = subprocess.run([sys.executable, "-c", f"import sys; sys.path[:0] = [{str(REPO)!r}, {str(REPO / 'tests')!r}]\n"
                           "from pathlib import Path\nfrom test_store_read_only import a_store\n"
                           f"a_store(Path({str(path)!r}))"], capture_output=True, text=True, timeout=120)
    assert made.returncode == 0, made.stderr
    return path


def snapshot(folder: Path) -> dict:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


def test_reading_commands_write_nothing_in_or_beside_the_store(tmp_path):
    folder = tmp_path / "study"
    folder.mkdir()
    path = a_store(folder / "runs.db")
    before = snapshot(folder)
    for args in READERS:
        done = run_tarp(tmp_path, "--db", f"sqlite:///{path}", *args, timeout=180)
        assert done.returncode == 0, (args, done.stderr)
        assert snapshot(folder) == before, args  # no -wal, no -shm, the same bytes
    copy = tmp_path / "copy.db"
    done = run_tarp(tmp_path, "--db", f"sqlite:///{path}", "runs", "backup", str(copy), timeout=180)
    assert done.returncode == 0, done.stderr
    assert snapshot(folder) == before
    assert open(copy, "rb").read(20)[18] == 1  # the copy is one self-contained file (rollback journal)


def test_a_read_only_store_refuses_writes_and_is_not_created(tmp_path):
    path = a_store_elsewhere(tmp_path / "runs.db")
    reader = Store(f"sqlite:///{path}", read_only=True)
    assert [r.method for r in reader.list_runs()] == ["atc"]
    with pytest.raises(Exception, match="readonly|read-only"):
        reader.start_run(kind="transfer", method="atc", suite="dmc", task="run", seed=1, config={})
    empty = tmp_path / "empty"
    empty.mkdir()
    done = run_tarp(empty, "runs", "list", timeout=120)
    assert done.returncode == 2 and "no store at" in done.stderr and "Traceback" not in done.stderr
    assert list(empty.iterdir()) == []  # no runs.db made by looking


def test_an_older_schema_is_read_from_a_migrated_copy(tmp_path):
    from alembic import command

    from tarp_core.store.engine import _alembic_config, create_store_engine, current_revisions

    path = a_store(tmp_path / "old.db")
    engine = create_store_engine(f"sqlite:///{path}")
    with engine.begin() as connection:
        command.downgrade(_alembic_config(connection), "0005")
    engine.dispose()
    before = hashlib.sha256(path.read_bytes()).hexdigest()
    reader = Store(f"sqlite:///{path}", read_only=True)
    assert [r.method for r in reader.list_runs()] == ["atc"]
    assert reader.list_runs()[0].key  # keys as the current schema computes them
    assert hashlib.sha256(path.read_bytes()).hexdigest() == before
    assert current_revisions(create_store_engine(f"sqlite:///{path}", read_only=True)) == ("0005",)


def test_a_store_without_write_permission_is_still_readable(tmp_path):
    """On a file system mounted read-only (root, as CI runs: root may write any file, not a read-only mount),
    else a file and folder without write permission."""
    folder = tmp_path / "shared"
    folder.mkdir()
    mounted = os.geteuid() == 0 and subprocess.run(["mount", "-t", "tmpfs", "-o", "size=16m", "tmpfs", str(folder)],
                                                   capture_output=True).returncode == 0
    if os.geteuid() == 0 and not mounted:
        pytest.skip("cannot mount a tmpfs here")
    try:
        path = a_store(folder / "runs.db")
        if mounted:
            subprocess.run(["mount", "-o", "remount,ro", str(folder)], check=True)
        else:
            path.chmod(0o444)
            folder.chmod(0o555)
        done = run_tarp(tmp_path, "--db", f"sqlite:///{path}", "runs", "list", "--json", timeout=120)
        assert done.returncode == 0, done.stderr
        assert '"method": "atc"' in done.stdout
        assert sorted(p.name for p in folder.iterdir()) == ["runs.db"]
    finally:
        if mounted:
            subprocess.run(["umount", "-l", str(folder)], capture_output=True)
        else:
            folder.chmod(0o755)


def test_no_lock_free_reader_stays_beside_a_writer_in_the_same_process(tmp_path):
    """An immutable reader takes no locks, and closing its file drops this process's locks on the file: a
    writer opened in the same process closes such readers first, and later readers read through the locks
    (without this, the tiny recipes' store was corrupted by the report of the recipe before)."""
    import sqlite3
    import sys

    from helpers import REPO
    from tarp_core.store.engine import readonly_sqlite_uri

    path = a_store_elsewhere(tmp_path / "runs.db")
    assert "immutable=1" in readonly_sqlite_uri(path)  # nothing writes it: read without locks, nothing beside
    reader = Store(f"sqlite:///{path}", read_only=True)
    assert len(reader.list_runs()) == 1
    writer = Store(f"sqlite:///{path}")
    assert "immutable=1" not in readonly_sqlite_uri(path)
    other = subprocess.Popen([sys.executable, "-c", f"import sys; sys.path[:0] = [{str(REPO)!r}]\n"
                              "from tarp_core.store import Store\n"
                              f"s = Store('sqlite:///{path}')\n"
                              "for seed in range(40):\n"
                              "    s.start_run('collect', method='expert', suite='dmc', task='walk', seed=seed)"
                              ".finish('completed')\n"])
    for seed in range(40):
        writer.start_run("collect", method="expert", suite="dmc", task="stand", seed=seed).finish("completed")
        assert len(reader.list_runs(kind="transfer")) == 1  # the reader reads on beside the writers
    assert other.wait(timeout=120) == 0
    assert len(writer.list_runs(kind="collect")) == 80
    assert sqlite3.connect(path).execute("PRAGMA integrity_check").fetchone() == ("ok",)
