"""A consistent copy of an SQLite store, taken while runs may be writing to it (SQLite's online backup),
to share a study's runs and metrics: `tarp report --db sqlite:///copy.db` reads it like the original."""

from __future__ import annotations

import sqlite3
from pathlib import Path

from tarp_core.errors import BadInput
from tarp_core.store.engine import parse_url, readonly_sqlite_uri


def backup_sqlite_store(url: str, dest, force: bool = False) -> Path:
    """Copy the SQLite store at `url` to the file `dest` (pages copied under SQLite's backup API, so the copy
    is one consistent state even while other processes write). BadInput for a store that is not an SQLite
    file, a missing store, or an existing `dest` without `force`."""
    parsed = parse_url(url)
    if parsed.get_backend_name() != "sqlite":
        raise BadInput(f"tarp runs backup copies SQLite stores; for {parsed.get_backend_name()} use its own "
                       "tools (PostgreSQL: pg_dump)")
    if not parsed.database or parsed.database == ":memory:":
        raise BadInput("the store is in memory: there is no file to copy")
    source, dest = Path(parsed.database), Path(dest)
    if not source.is_file():
        raise BadInput(f"no store at {source}")
    if dest.resolve() == source.resolve():
        raise BadInput(f"{dest} is the store itself")
    if dest.exists() and not force:
        raise BadInput(f"{dest} already exists; pass --force to overwrite it")
    dest.parent.mkdir(parents=True, exist_ok=True)
    partial = dest.with_name(dest.name + ".partial")
    partial.unlink(missing_ok=True)
    src = sqlite3.connect(readonly_sqlite_uri(source), uri=True, timeout=30)  # nothing written beside it
    try:
        out = sqlite3.connect(partial)
        try:
            src.backup(out)
            out.execute("PRAGMA journal_mode=DELETE")  # one self-contained file, no -wal beside it
        finally:
            out.close()
    finally:
        src.close()
    partial.replace(dest)  # a crash mid-copy leaves no half file under the real name
    return dest
