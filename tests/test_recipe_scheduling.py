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


def test_an_interrupted_pretraining_continues_in_the_same_run_when_the_recipe_runs_again(tmp_path):
    import pytest

    path = tmp_path / "resume.toml"
    path.write_text(walker_recipe(["tarp-bc"], ["pretrained"], "[scales.tiny]\npretrain_steps = 40\n"
                                  "pretrain_set = { batch_size = 8, checkpoint_every = 10, log_every = 5 }"))
    store = Store(f"sqlite:///{tmp_path}/runs.db")

    def interrupt(phase, done, total=None, **fields):
        if phase.startswith("pretrain tarp-bc") and done >= 25:
            raise KeyboardInterrupt  # Ctrl-C after the checkpoint at step 20

    with pytest.raises(KeyboardInterrupt):
        run_recipe(load_recipe(str(path)), "tiny", store, root=tmp_path, progress=interrupt)
    [stopped] = store.list_runs(kind="pretrain")
    assert stopped.status == "interrupted"
    result = run_recipe(load_recipe(str(path)), "tiny", store, root=tmp_path)
    assert not result.failed
    [run] = store.list_runs(kind="pretrain")
    assert run.id == stopped.id and run.status == "completed"  # the same run, not a second one
    steps = [m.step for m in store.metrics(run.id, "loss")]
    assert steps == sorted(set(steps)) and steps[-1] == 40 and 20 in steps  # rows after step 20 logged once
    assert run.checkpoint_path.startswith(str(tmp_path / "checkpoints"))  # under the recipe's root, not the cwd


def test_with_few_slots_a_study_fills_in_one_comparison_at_a_time():
    from tarp_core.recipes import plan
    from tarp_core.recipes.runner import _priorities

    jobs = plan(load_recipe("walker-study"), "medium")
    priority = _priorities(jobs)
    order = [j for j in sorted(jobs, key=lambda j: priority[j.key])]
    stages = [j.stage for j in order]
    assert set(stages[:stages.index("transfer")]) <= {"collect", "probe", "pretrain"}
    assert {j.stage for j in order[:58]} == {"collect", "probe"}  # minutes each: whenever they are ready
    heavy = [("pretrain " + j.params["method"]) if j.stage == "pretrain" else j.params["source"]
             for j in order if j.stage in ("pretrain", "transfer")]
    firsts = list(dict.fromkeys(heavy))
    assert firsts[:5] == ["oracle", "pretrain tarp-bc", "tarp-bc", "scratch", "pretrain atc"]
    assert firsts[-2:] == ["pretrain policy-bc", "policy-transfer"]
    assert heavy[:1 + 5 + 1 + 5] == ["oracle"] * 5 + ["pretrain tarp-bc"] + ["tarp-bc"] * 5 + ["scratch"]


def test_finished_pretrainings_are_found_at_once_when_a_study_resumes(tmp_path):
    path = tmp_path / "resume.toml"
    path.write_text(walker_recipe(["tarp-bc", "atc"], ["pretrained"]))
    store = Store(f"sqlite:///{tmp_path}/runs.db")
    assert not run_recipe(load_recipe(str(path)), "tiny", store, root=tmp_path).failed
    lines = []
    again = run_recipe(load_recipe(str(path)), "tiny", store, root=tmp_path, log=lines.append)
    assert {j.status for j in again.jobs} == {"reused"}
    stages = [line.split("] ", 1)[1].split()[0] for line in lines]
    # the driver looks finished pretrainings up itself: none waits for a slot behind a transfer
    assert stages.index("transfer") > max(i for i, s in enumerate(stages) if s == "pretrain")


def test_a_study_restored_without_its_files_remakes_only_what_a_run_still_to_do_needs(tmp_path):
    """A store copy on a fresh machine: every dataset and checkpoint gone, tarp-bc's comparison complete and
    atc's transfer interrupted. atc's pretraining and the collections it reads are made again; tarp-bc's
    pretraining, whose every dependent is done, is reused as it stands."""
    import shutil

    import pytest

    path = tmp_path / "restored.toml"
    path.write_text(walker_recipe(["tarp-bc", "atc"], ["pretrained"]))
    store = Store(f"sqlite:///{tmp_path}/runs.db")

    def interrupt_atc_transfer(phase, done, total=None, **fields):
        if phase.startswith("transfer") and "atc" in phase:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_recipe(load_recipe(str(path)), "tiny", store, root=tmp_path, progress=interrupt_atc_transfer)
    before = {r.id: (r.kind, r.method, r.status) for r in store.list_runs()}
    assert sorted(s for k, m, s in before.values() if k == "transfer") == ["completed", "interrupted"]
    for folder in ("datasets", "checkpoints"):
        shutil.rmtree(tmp_path / folder, ignore_errors=True)

    result = run_recipe(load_recipe(str(path)), "tiny", store, root=tmp_path)
    assert not result.failed
    made = [(r.kind, r.method) for r in store.list_runs() if r.id not in before]
    assert [m for k, m in made if k == "pretrain"] == ["atc"]  # tarp-bc's is not made again
    assert any(k == "collect" for k, _ in made)  # atc's pretraining reads the datasets again
    pretrainings = {j.output: j.status for j in result.jobs if j.stage == "pretrain"}
    assert sorted(pretrainings.values()) == ["done", "reused"]
    transfers = [store.get_run(j.run_id) for j in result.jobs if j.stage == "transfer"]
    assert [r.status for r in transfers] == ["completed", "completed"]
    assert [r.method for r in transfers if r.id in before and before[r.id][2] == "completed"] == ["tarp-bc"]
