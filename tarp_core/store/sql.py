"""The store's tables and the SQL helpers its modules share."""

from datetime import datetime, timezone

from sqlalchemy import insert

from tarp_core.store.models import Artifact, Dataset, JobClaim, Metric, Run, RunDataset, RunTag, StoreInfo

RUNS, METRICS, DATASETS = Run.__table__, Metric.__table__, Dataset.__table__
RUN_DATASETS, ARTIFACTS, RUN_TAGS = RunDataset.__table__, Artifact.__table__, RunTag.__table__
STORE_INFO, CLAIMS = StoreInfo.__table__, JobClaim.__table__


def conflict_insert(conn, table):
    """INSERT ... ON CONFLICT for this connection's database (SQLite, PostgreSQL), else None."""
    name = conn.dialect.name
    if name == "postgresql":
        from sqlalchemy.dialects.postgresql import insert as dialect_insert
    elif name == "sqlite":
        from sqlalchemy.dialects.sqlite import insert as dialect_insert
    else:
        return None
    return dialect_insert(table)


def aware(moment: datetime) -> datetime:
    """A stored timestamp as an aware UTC datetime (SQLite gives them back naive)."""
    return moment if moment.tzinfo is not None else moment.replace(tzinfo=timezone.utc)


def insert_once(conn, table, rows, existing_query, key_columns) -> None:
    """Insert the rows whose primary key is not there yet. With ON CONFLICT DO NOTHING where the
    database has it, so that two processes adding the same row at once both succeed (PostgreSQL's
    read committed transactions would otherwise let both see it missing and one fail)."""
    if not rows:
        return
    statement = conflict_insert(conn, table)
    if statement is not None:
        conn.execute(statement.on_conflict_do_nothing(), rows)
        return
    have = {tuple(getattr(r, c) for c in key_columns) for r in conn.execute(existing_query)}
    rows = [row for row in rows if tuple(row[c] for c in key_columns) not in have]
    if rows:
        conn.execute(insert(table), rows)
