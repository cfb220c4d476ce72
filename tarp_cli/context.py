"""Global CLI state: the store URL and verbosity, set by the top-level options."""

import os
from dataclasses import dataclass
from typing import Optional

DEFAULT_DB = "sqlite:///runs.db"


@dataclass
class CliState:
    db_url: str = DEFAULT_DB
    verbose: bool = False
    _store: Optional[object] = None
    _store_url: Optional[str] = None


state = CliState()


def db_url_from_env() -> str:
    return os.environ.get("TARP_DB", DEFAULT_DB)


def get_store(read_only: bool = False):
    """The experiment store named by --db / TARP_DB, opened (and migrated) once per process. `read_only`: for
    commands that only read (report, runs list/show, experiment show): nothing is written in the store or
    beside it, a missing store is not created, and an older schema is read from a migrated copy."""
    if state._store is None or state._store_url != (state.db_url, read_only):
        from tarp_core.store import Store

        state._store, state._store_url = Store(state.db_url, read_only=read_only), (state.db_url, read_only)
    return state._store


def existing_store(read_only: bool = True):
    """The store --db / TARP_DB names, or None when it is an SQLite file that does not exist (the command
    creates none): for commands that look at a store without making one (experiment show, datasets
    verify, --dry-run)."""
    from pathlib import Path

    url = state.db_url
    if url.startswith("sqlite:///") and url != "sqlite:///:memory:" and \
            not Path(url[len("sqlite:///"):]).expanduser().exists():
        return None
    return get_store(read_only=read_only)


def dry_run_store():
    """The store a --dry-run looks at: the existing one, read-only, or (none there yet) an empty one in memory,
    named in messages as the store that is not there."""
    store = existing_store()
    if store is None:
        from tarp_core.store import Store

        store = Store("sqlite://")
        store.display_url = f"{state.db_url} (no store there yet)"
    return store
