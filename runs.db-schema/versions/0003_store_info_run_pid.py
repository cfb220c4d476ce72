"""Store identity and run ownership: a one-row `store_info` table holding the store's uid (a UUID
made once per database, so that a checkpoint can record which store wrote it), and `runs.pid`, the
process that is running (or last ran) a run, set on start and on resume.

Revision ID: 0003
Revises: 0002
Create Date: 2027-01-10
"""

import uuid
from datetime import datetime, timezone

from alembic import op
import sqlalchemy as sa

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None

Timestamp = sa.DateTime(timezone=True)


def upgrade() -> None:
    store_info = op.create_table(
        "store_info",
        sa.Column("uid", sa.String(36), nullable=False),
        sa.Column("created_at", Timestamp, nullable=False),
        sa.PrimaryKeyConstraint("uid", name="pk_store_info"),
    )
    # Existing stores get their uid here too: the upgrade that creates the table fills it.
    op.bulk_insert(store_info, [{"uid": str(uuid.uuid4()), "created_at": datetime.now(timezone.utc)}])
    op.add_column("runs", sa.Column("pid", sa.Integer(), nullable=True))  # ALTER TABLE, on SQLite too


def downgrade() -> None:
    # A plain ALTER TABLE ... DROP COLUMN (SQLite >= 3.35 has it), not batch mode: batch mode would
    # copy and drop `runs`, and with foreign keys on, dropping it cascades into metrics and the rest.
    op.drop_column("runs", "pid")
    op.drop_table("store_info")
