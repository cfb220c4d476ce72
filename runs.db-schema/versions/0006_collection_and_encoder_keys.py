"""Keys that survive a lost workspace: a dataset a tarp collection wrote enters the key of a run that read
it as that collection's key, not as the file's checksum (a collection made again writes the same
episodes in other bytes), and an encoder run a transfer or probe names (`"encoder": "5"`,
`"policy-transfer:5"`) as that run's key, not its id (tarp_core.store.keys). So a study's store taken
to a machine without its files (docs/studies/) makes the data and the encoders again under the same
keys, and keeps the transfers and probes made on the first machine.

Every run's key is computed again here, in id order (an encoder run before the runs that name it),
with the key definition of this revision; a run without a key (0005) keeps none. The schema does not
change.

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-17
"""

import json

from alembic import op
import sqlalchemy as sa

revision = "0006"
down_revision = "0005"
branch_labels = None
depends_on = None


def _rekey(head: bool) -> None:
    """Every keyed run's key: this revision's definition (`head`), else 0005's (checksums, encoder ids)."""
    from tarp_core.store.keys import data_identity, encoder_run, run_key

    conn = op.get_bind()
    runs = conn.execute(sa.text("SELECT id, kind, method, suite, task, seed, config, key FROM runs ORDER BY id")).all()
    keys = {row.id: row.key for row in runs}
    data = {}
    for run_id, checksum, collect_run in conn.execute(sa.text(
            "SELECT rd.run_id, d.checksum, d.collect_run_id FROM run_datasets rd "
            "JOIN datasets d ON d.id = rd.dataset_id")):
        data.setdefault(run_id, []).append((checksum, collect_run))
    for row in runs:
        if row.key is None:
            continue
        config = json.loads(row.config) if isinstance(row.config, str) else (row.config or {})
        read = data.get(row.id, [])
        identities = [data_identity(c, keys.get(collect_run) if head and collect_run else None) for c, collect_run in read]
        named = encoder_run(row.kind, config)
        encoder_key = keys.get(named) if head and named is not None else None
        keys[row.id] = run_key(row.kind, row.method, row.suite, row.task, row.seed, config, identities, encoder_key)
        conn.execute(sa.text("UPDATE runs SET key = :key WHERE id = :id"), {"key": keys[row.id], "id": row.id})


def upgrade() -> None:
    _rekey(head=True)


def downgrade() -> None:
    _rekey(head=False)
