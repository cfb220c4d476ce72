"""Every completed run of the committed study stores keeps its key: recomputed from its recorded row (kind,
method, suite, task, seed, config, datasets, encoder run) with today's code, it equals the key the store
holds, which is what the runner finds it by. A refactor that changes what enters a key (a config entry
renamed, a default recorded that was not) fails here before it orphans a study."""

from pathlib import Path

import pytest

from tarp_core.store import Store
from tarp_core.store.keys import run_key

STUDIES = sorted((Path(__file__).resolve().parents[1] / "docs" / "studies").glob("*.db"))


@pytest.mark.parametrize("path", STUDIES, ids=[p.name for p in STUDIES])
def test_every_completed_run_of_a_study_store_keeps_its_key(path):
    store = Store(f"sqlite:///{path}", read_only=True)
    try:
        runs = store.list_runs(status="completed")
        assert runs, f"{path.name} holds no completed run"
        changed = []
        for run in runs:
            dataset_ids = [d.id for d in store.run_datasets(run.id)]
            identities, encoder_key = store.key_inputs(run.kind, run.config, dataset_ids)
            key = run_key(run.kind, run.method, run.suite, run.task, run.seed, run.config, identities, encoder_key)
            if key != run.key:
                changed.append(f"run {run.id} ({run.kind} {run.method} seed {run.seed}): {run.key} -> {key}")
        assert not changed, f"{len(changed)} of {len(runs)} keys of {path.name} changed:\n" + "\n".join(changed[:10])
    finally:
        store.close()


def test_the_study_stores_are_here():
    assert {"walker-study.db", "walker-study-v2.db"} <= {p.name for p in STUDIES}
