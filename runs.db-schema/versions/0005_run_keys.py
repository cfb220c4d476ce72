"""Run keys: `runs.key`, a hash of what a run computes (its kind, suite, task, seed, config without the
runtime keys, and the checksums of the datasets it read: tarp_core.store.keys.run_key), indexed, so
"is this run already done?" is one look-up (Store.find_by_key).

Existing runs get their key here, computed from their stored row and datasets with the key definition
of this revision. A run keeps NULL (and is never found by key, so a recipe makes its job again) where
the key cannot be computed: a kind the key does not know, or a dataset it read with no checksum.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-16
"""

import json

from alembic import op
import sqlalchemy as sa

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None


def upgrade() -> None:
    from tarp_core.store.keys import DERIVED_KEYS, run_key

    op.add_column("runs", sa.Column("key", sa.String(64), nullable=True))  # ALTER TABLE, on SQLite too
    op.create_index("ix_runs_key", "runs", ["key"])
    conn = op.get_bind()
    checksums = {}
    for run_id, checksum in conn.execute(sa.text(
            "SELECT rd.run_id, d.checksum FROM run_datasets rd JOIN datasets d ON d.id = rd.dataset_id")):
        checksums.setdefault(run_id, []).append(checksum)
    runs = conn.execute(sa.text("SELECT id, kind, method, suite, task, seed, config FROM runs")).all()
    for row in runs:
        sums = checksums.get(row.id, [])
        if row.kind not in DERIVED_KEYS or any(not c for c in sums):
            continue  # NULL: see the module docstring
        config = json.loads(row.config) if isinstance(row.config, str) else (row.config or {})
        key = run_key(row.kind, row.method, row.suite, row.task, row.seed, config, sums)
        conn.execute(sa.text("UPDATE runs SET key = :key WHERE id = :id"), {"key": key, "id": row.id})


def downgrade() -> None:
    # Plain DROP INDEX / DROP COLUMN, not batch mode (see 0003: batch mode would copy and drop `runs`).
    op.drop_index("ix_runs_key", table_name="runs")
    op.drop_column("runs", "key")
