"""Recipes run jobs as their inputs become ready, not stage by stage: with two workers, a transfer starts
as soon as the pretraining run it needs is done, while a slower pretraining is still running."""

from helpers import walker_recipe
from tarp_core.recipes import load_recipe, run_recipe
from tarp_core.store import Store

RECIPE = walker_recipe(["tarp-bc", "pred-o"], ["pretrained"], "[scales.tiny]\npred_steps = 120")


def test_a_transfer_starts_once_its_own_pretraining_is_done(tmp_path):
    path = tmp_path / "schedule.toml"
    path.write_text(RECIPE)
    store = Store(f"sqlite:///{tmp_path}/runs.db")
    result = run_recipe(load_recipe(str(path)), "tiny", store, workers=2, root=tmp_path)
    assert not result.failed
    runs = {(r.kind, r.method): store.get_run(r.id) for r in store.list_runs() if r.kind in ("pretrain", "transfer")}
    quick_transfer, slow_pretrain = runs[("transfer", "tarp-bc")], runs[("pretrain", "pred-o")]
    assert quick_transfer.started_at < slow_pretrain.ended_at  # not held back until every pretraining ended
    assert runs[("transfer", "pred-o")].started_at >= slow_pretrain.ended_at
