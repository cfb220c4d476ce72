"""Job claims: which runner is doing a recipe job now, with a lease its heartbeat renews, so that two
`tarp experiment run` of one recipe against one store never do the same job twice.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-16
"""

from alembic import op
import sqlalchemy as sa

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None

Timestamp = sa.DateTime(timezone=True)


def upgrade() -> None:
    op.create_table(
        "job_claims",
        sa.Column("key", sa.String(255), nullable=False),
        sa.Column("owner", sa.String(128), nullable=False),
        sa.Column("host", sa.String(255), nullable=True),
        sa.Column("pid", sa.Integer(), nullable=True),
        sa.Column("claimed_at", Timestamp, nullable=False),
        sa.Column("lease_until", Timestamp, nullable=False),
        sa.PrimaryKeyConstraint("key", name="pk_job_claims"),
    )


def downgrade() -> None:
    op.drop_table("job_claims")
