"""A real PostgreSQL server for the store tests: one per test session, on 127.0.0.1.

    from postgres_fixtures import postgres_server, postgres_url  # noqa: F401  (in a test module)

`postgres_server` starts one `LocalPostgres` (Debian's postgresql binaries; as root the server runs
as the user `postgres`) the first time a test asks for it, whichever module asks, and stops it and
deletes its folder when the session ends. `postgres_url` is a fresh, empty database on it for one
test. Where the server cannot be had (PostgreSQL or psycopg not installed, no user `postgres` as
root, initdb or start failing), both skip, and the skip reason says which.

The server's folder is a `tarp-test-postgres-*` folder in the system's temporary directory, not
under pytest's tmp: as root, pytest's folders are 0700, and every new pytest session on the machine
(another checkout's included) resets /tmp/pytest-of-root to 0700 and prunes old sessions, which
locked the server (running as `postgres`) out of its own files in the middle of a run. Folders
left by a killed session (no server running in them) are removed when the next one starts.
"""

import itertools
import os
import shutil
import tempfile
import time
from pathlib import Path

import pytest

from tarp_core.store.local_postgres import LocalPostgres, PostgresUnavailable

PREFIX = "tarp-test-postgres-"
_SHARED = {}
_NAMES = itertools.count()


def _remove_stale_folders(max_age_s: float = 600.0) -> None:
    for folder in Path(tempfile.gettempdir()).glob(PREFIX + "*"):
        try:
            if time.time() - folder.stat().st_mtime < max_age_s:
                continue
            pid_file = folder / "server" / "data" / "postmaster.pid"
            if pid_file.exists():
                pid = int(pid_file.read_text().split()[0])
                try:
                    os.kill(pid, 0)
                    continue  # a server still runs there
                except ProcessLookupError:
                    pass
            shutil.rmtree(folder, ignore_errors=True)
        except (OSError, ValueError, IndexError):
            continue


def shared_server() -> LocalPostgres:
    """The session's server, started on first use; pytest.skip(reason) where it cannot be had."""
    if "server" not in _SHARED and "reason" not in _SHARED:
        _remove_stale_folders()
        folder = Path(tempfile.mkdtemp(prefix=PREFIX))
        os.chmod(folder, 0o711)  # the server's user (postgres, when we are root) must get through
        server = LocalPostgres(folder / "server", durable=False)
        try:
            server.start()
            _SHARED["server"] = server
        except PostgresUnavailable as err:
            shutil.rmtree(folder, ignore_errors=True)
            _SHARED["reason"] = f"no PostgreSQL server for the store tests: {err}"
    if "reason" in _SHARED:
        pytest.skip(_SHARED["reason"])
    return _SHARED["server"]


def _stop_shared() -> None:
    server = _SHARED.get("server")
    if server is not None:
        server.stop()
        shutil.rmtree(server.directory.parent, ignore_errors=True)


@pytest.fixture(scope="session")
def postgres_server():
    server = shared_server()
    yield server
    _stop_shared()  # idempotent: every module that imported this fixture ends here at session end


@pytest.fixture
def postgres_url(postgres_server):
    """A fresh empty database on the session's server, dropped after the test."""
    name = f"tarp_test_{os.getpid()}_{next(_NAMES)}"
    url = postgres_server.create_database(name)
    yield url
    try:
        postgres_server.drop_database(name)
    except Exception:  # noqa: BLE001 - the server goes with the session anyway
        pass
