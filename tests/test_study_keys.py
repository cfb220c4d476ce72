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


def test_an_entry_recorded_at_its_legacy_value_keeps_the_key_and_another_value_makes_a_new_one():
    """sac.encoder_tau was fixed in code (0.05) before transfers recorded it: a transfer recording 0.05 has
    the key of one that recorded nothing; one at 0.1 (now overridable) has a key of its own."""
    from tarp_core.config import sac_config
    from tarp_core.errors import BadInput
    from tarp_core.store.keys import with_legacy_values

    config = sac_config("dmc")
    assert config["sac.encoder_tau"] == 0.05
    before = {k: v for k, v in config.items() if k != "sac.encoder_tau"}
    key = lambda c: run_key("transfer", None, "dmc", "run", 0, c)  # noqa: E731
    assert key(config) == key(before)
    assert key(sac_config("dmc", overrides={"sac.encoder_tau": 0.1})) != key(before)
    with pytest.raises(BadInput, match="encoder_tau"):
        sac_config("dmc", overrides={"sac.encoder_tau": 2.0})
    assert with_legacy_values("transfer", before)["sac.encoder_tau"] == 0.05  # a resumed old run's value
    assert with_legacy_values("transfer", {"sac.encoder_tau": 0.1})["sac.encoder_tau"] == 0.1
