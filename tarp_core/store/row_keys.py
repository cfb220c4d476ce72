"""The store's side of run keys (tarp_core.store.keys): a recorded run's key computed from its row, its
datasets and the key of the encoder run it names, inside the transaction that changes any of them."""

from typing import List, Optional, Tuple

from sqlalchemy import select, update

from tarp_core.store.keys import data_identity, encoder_run, run_key
from tarp_core.store.sql import DATASETS, RUN_DATASETS, RUNS


def store_key(conn, run_id) -> None:
    """Set a run's key (tarp_core.store.keys) from its row, its datasets (whenever either changes) and
    the key of the encoder run its config names."""
    row = conn.execute(select(RUNS).where(RUNS.c.id == int(run_id))).one()
    dataset_ids = conn.execute(select(RUN_DATASETS.c.dataset_id)
                               .where(RUN_DATASETS.c.run_id == int(run_id))).scalars().all()
    identities, encoder_key = key_inputs(conn, row.kind, row.config, dataset_ids)
    key = run_key(row.kind, row.method, row.suite, row.task, row.seed, row.config, identities, encoder_key)
    conn.execute(update(RUNS).where(RUNS.c.id == int(run_id)).values(key=key))


def key_inputs(conn, kind: str, config, dataset_ids) -> Tuple[List[str], Optional[str]]:
    """What a run's datasets and its encoder run stand as in its key (tarp_core.store.keys): each dataset's
    data_identity (its collect run's key, else its checksum), and the key of the run config names."""
    collection = RUNS.alias("collection")
    data = conn.execute(select(DATASETS.c.checksum, collection.c.key)
                        .select_from(DATASETS.outerjoin(collection, collection.c.id == DATASETS.c.collect_run_id))
                        .where(DATASETS.c.id.in_([int(i) for i in dataset_ids]))).all() if dataset_ids else []
    named = encoder_run(kind, config)
    encoder_key = None if named is None else conn.execute(select(RUNS.c.key).where(RUNS.c.id == named)).scalar()
    return [data_identity(checksum, collect_key) for checksum, collect_key in data], encoder_key
