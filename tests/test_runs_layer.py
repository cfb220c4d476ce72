"""The run layer (tarp_core.runs): specs round-trip, their keys are the keys the store gives the runs
they make (and migration 0005 gives runs made before it), and a recipe reuses a run by key unless its
files are gone."""

import json
import os
import shutil
import subprocess
import sys
from dataclasses import replace

import pytest
from sqlalchemy import text

from helpers import REPO, walker_recipe, write_squares
from helpers import pretrain_squares as squares
from postgres_fixtures import postgres_server, postgres_url  # noqa: F401 - fixtures
from tarp_core.runs import collect, expert, pretrain, probe, saliency, transfer
from tarp_core.store import Store
from tarp_core.store import engine as store_engine

TINY_PRETRAIN = {"steps": 2, "batch_size": 8, "log_every": 1, "checkpoint_every": 2}
TINY_SAC = {"steps": 40, "sac.initial_steps": 10, "eval_every": 20, "eval_episodes": 1, "sac.hidden": 32,
            "sac.batch_size": 8, "eval_episode_steps": 10, "episode_steps": 20}


@pytest.fixture(params=["sqlite", "postgresql"])
def url(request, tmp_path):
    """A fresh SQLite file, and a fresh PostgreSQL database."""
    return f"sqlite:///{tmp_path}/runs.db" if request.param == "sqlite" else request.getfixturevalue("postgres_url")


def test_every_spec_round_trips_through_json(tmp_path):
    specs = [collect.CollectSpec("dmc", ("walk", "stand"), episodes=3, env_options={"image_size": 32},
                                 workspace=tmp_path),
             expert.ExpertSpec("dmc", ("stand",), overrides={"steps": 10}, workspace=tmp_path),
             pretrain.PretrainSpec("tarp-bc", suite="dmc", data=("datasets/dmc",), overrides=TINY_PRETRAIN,
                                   workspace=tmp_path),
             transfer.TransferSpec("dmc", "3", seeds=(0, 1), algo="sqil", demos=("d.h5",), overrides=TINY_SAC,
                                   workspace=tmp_path),
             probe.ProbeSpec("scratch", "background", data=("a.h5",), overrides={"steps": 3}, workspace=tmp_path),
             saliency.SaliencySpec("4", frames=2, reduce="l2", workspace=tmp_path)]
    for spec in specs:
        values = json.loads(json.dumps(spec.to_dict()))
        assert values["kind"] == spec.kind and values["workspace"] == str(tmp_path.resolve())
        assert type(spec).from_dict(values) == spec
    with pytest.raises(ValueError, match="not a probe spec"):
        probe.ProbeSpec.from_dict(specs[0].to_dict())
    with pytest.raises(ValueError, match="unknown pretrain spec fields: colour"):
        pretrain.PretrainSpec.from_dict({**specs[2].to_dict(), "colour": "red"})


def test_the_workspace_defaults_to_the_working_directory_and_is_recorded(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    spec = pretrain.PretrainSpec("atc")
    assert spec.workspace == str(tmp_path.resolve()) and spec.to_dict()["workspace"] == spec.workspace


_KEY_IN_A_FRESH_PROCESS = """
import json, sys
from tarp_core.runs import pretrain
print(pretrain.key(pretrain.PretrainSpec.from_dict(json.loads(sys.argv[1]))))
"""


def test_a_key_is_stable_across_processes_and_changes_with_config_data_and_seed(tmp_path):
    squares(tmp_path)
    spec = pretrain.PretrainSpec("tarp-bc", suite="dmc", data=("datasets/dmc",), overrides=TINY_PRETRAIN,
                                 workspace=tmp_path)
    key = pretrain.key(spec)
    there = subprocess.run([sys.executable, "-c", _KEY_IN_A_FRESH_PROCESS, json.dumps(spec.to_dict())],
                           capture_output=True, text=True, cwd=REPO, check=True,
                           env=dict(os.environ, PYTHONHASHSEED="123"))
    assert there.stdout.strip() == key
    runtime = replace(spec, overrides={**TINY_PRETRAIN, "threads": 2, "device": "cpu"})
    assert pretrain.key(runtime) == key  # runtime keys do not make a run different
    assert pretrain.key(replace(spec, overrides={**TINY_PRETRAIN, "lr": 3e-4})) != key
    assert pretrain.key(replace(spec, overrides={**TINY_PRETRAIN, "seed": 1})) != key
    assert pretrain.key(replace(spec, method="atc")) != key
    write_squares(tmp_path / "datasets" / "dmc" / "walk-expert.h5", "walk", episodes=2, steps=6, seed=7)
    assert pretrain.key(spec) != key  # other data: another checksum

    run_spec = transfer.TransferSpec("dmc", "oracle", seeds=(0, 1), overrides=TINY_SAC, workspace=tmp_path)
    keys = transfer.keys(run_spec)
    assert len(set(keys.values())) == 2  # one run per seed
    assert transfer.keys(replace(run_spec, device="cuda", threads=2, seed_batch=1)) == keys
    assert transfer.keys(replace(run_spec, seeds=(1,)))[1] == keys[1]  # a seed's key is its own
    assert transfer.keys(replace(run_spec, finetune=True)) != keys


def test_the_key_of_a_spec_is_the_key_the_store_gives_its_run_and_reuse_needs_the_files(tmp_path):
    squares(tmp_path)
    store = Store(f"sqlite:///{tmp_path}/runs.db")
    spec = pretrain.PretrainSpec("tarp-bc", suite="dmc", overrides=TINY_PRETRAIN, workspace=tmp_path)
    made = pretrain.run(spec, store)
    record = store.get_run(made.run_id)
    assert record.key == pretrain.key(spec, store) == pretrain.key(spec)  # the store's checksums are the bytes'
    assert record.checkpoint_path.startswith(str(tmp_path / "checkpoints"))
    assert pretrain.run(spec, store).run_id == made.run_id + 1  # without reuse a spec makes a run ...
    again = pretrain.run(replace(spec, reuse=True), store)  # ... with it, the run of its key is found
    assert (again.status, again.run_id) == ("reused", made.run_id + 1)
    encoder = str(made.run_id)

    probed = probe.run(probe.ProbeSpec(encoder, "state", overrides={"steps": 2, "log_every": 1}, workspace=tmp_path),
                       store)
    probe_spec = probe.ProbeSpec(encoder, "state", overrides={"steps": 2, "log_every": 1}, reuse=True,
                                 workspace=tmp_path)
    assert store.get_run(probed.run_id).key == probe.key(probe_spec, store)
    assert probe.run(probe_spec, store).status == "reused"

    maps_spec = saliency.SaliencySpec(encoder, frames=2, reuse=True, workspace=tmp_path)
    drawn = saliency.run(maps_spec, store)
    assert drawn.status == "done" and store.get_run(drawn.run_id).key == saliency.key(maps_spec, store)
    assert drawn.result["png"].startswith(str(tmp_path / "reports" / "saliency"))
    assert saliency.run(maps_spec, store).run_id == drawn.run_id
    os.remove(drawn.result["png"])  # its output is gone: not done
    redrawn = saliency.run(maps_spec, store)
    assert redrawn.status == "done" and redrawn.run_id != drawn.run_id

    os.remove(store.get_run(again.run_id).checkpoint_path)
    os.remove(record.checkpoint_path)
    remade = pretrain.run(replace(spec, reuse=True), store)
    assert remade.status == "done" and remade.run_id > redrawn.run_id


def test_collect_and_transfer_keys_are_their_runs_keys(tmp_path):
    store = Store(f"sqlite:///{tmp_path}/runs.db")
    spec = collect.CollectSpec("dmc", ("walk",), episodes=1, max_steps=4, workspace=tmp_path)
    [collected] = collect.run(spec, store)
    assert collected.result.path == tmp_path / "datasets" / "dmc" / "walk-expert.h5"
    assert store.get_run(collected.run_id).key == collect.key(spec, "walk")
    [reused] = collect.run(replace(spec, reuse=True), store)
    assert (reused.status, reused.run_id) == ("reused", collected.run_id)
    os.remove(collected.result.path)  # gone: collected again
    [again] = collect.run(replace(spec, reuse=True), store)
    assert again.status == "done" and again.result.path.is_file()

    run_spec = transfer.TransferSpec("dmc", "oracle", task="run", seeds=(0, 1), overrides=TINY_SAC,
                                     distractors="none", workspace=tmp_path)
    outcomes = transfer.run(run_spec, store)
    keys = transfer.keys(run_spec)
    assert [store.get_run(o.run_id).key for o in outcomes] == [keys[0], keys[1]]
    assert all(store.get_run(o.run_id).checkpoint_path.startswith(str(tmp_path / "checkpoints")) for o in outcomes)
    os.remove(store.get_run(outcomes[1].run_id).checkpoint_path)  # its curve is in the store: still done
    again = transfer.run(replace(run_spec, reuse=True), store)
    assert [(o.status, o.run_id) for o in again] == [("reused", o.run_id) for o in outcomes]


def test_a_sqil_key_counts_its_demonstrations_by_checksum(tmp_path):
    store = Store(f"sqlite:///{tmp_path}/runs.db")
    demos = collect.CollectSpec("dmc", ("run",), episodes=1, max_steps=12, distractors="none",
                                supervision="demonstrations", workspace=tmp_path)
    [collected] = collect.run(demos, store)
    spec = transfer.TransferSpec("dmc", "oracle", task="run", algo="sqil", overrides=TINY_SAC, distractors="none",
                                 demos=("datasets/dmc/run-expert.h5",), workspace=tmp_path)
    [made] = transfer.run(spec, store)
    record = store.get_run(made.run_id)
    assert record.config["algo"] == "sqil" and record.key == transfer.keys(spec, store)[0]
    assert transfer.keys(replace(spec, demos=()), store) == transfer.keys(spec, store)  # the store's default demos
    assert transfer.keys(replace(spec, algo=None), store) != transfer.keys(spec, store)  # SAC


def test_expert_keys_and_reuse_need_the_weight_files(tmp_path):
    store = Store(f"sqlite:///{tmp_path}/runs.db")
    tiny = {"steps": 60, "sac.initial_steps": 40, "eval_every": 60, "eval_episodes": 1, "sac.hidden": 16,
            "sac.batch_size": 8}
    spec = expert.ExpertSpec("dmc", ("stand",), overrides=tiny, out="weights", reuse=True, workspace=tmp_path)
    made = expert.run(spec, store)
    assert made.status == "done" and store.get_run(made.run_id).key == expert.key(spec)
    assert expert.run(spec, store).status == "reused"
    os.remove(expert.weight_paths(spec)["stand"])
    again = expert.run(spec, store)
    assert again.status == "done" and expert.weight_paths(spec)["stand"].is_file()


def test_migration_0005_fills_the_keys_of_runs_made_before_it(tmp_path, url):
    from alembic import command

    from tarp_core.objectives import pretrain_config
    from tarp_core.data.hdf5 import dataset_checksum

    folder = squares(tmp_path)
    files = sorted(str(p) for p in folder.glob("*.h5"))
    engine = store_engine.create_store_engine(url)
    config = {**pretrain_config("tarp-bc", "dmc", TINY_PRETRAIN), "threads": 3}
    with engine.begin() as conn:
        command.upgrade(store_engine._alembic_config(conn), "0004")
        conn.execute(text("INSERT INTO runs (id, kind, method, suite, seed, config, status, created_at) VALUES "
                          "(1, 'pretrain', 'tarp-bc', 'dmc', 0, :config, 'completed', '2026-01-01 00:00:00'), "
                          "(2, 'pretrain', 'tarp-bc', 'dmc', 0, :config, 'interrupted', '2026-01-01 00:00:00')"),
                     {"config": json.dumps(config)})
        for i, path in enumerate(files, start=1):
            conn.execute(text("INSERT INTO datasets (id, path, suite, task, policy, episodes, steps, size_bytes, "
                              "checksum, supervision, created_at, updated_at) VALUES (:id, :path, 'dmc', 'x', "
                              "'expert', 2, 12, 1, :sum, 'rewards', '2026-01-01', '2026-01-01')"),
                         {"id": i, "path": path, "sum": dataset_checksum(path)})
            conn.execute(text("INSERT INTO run_datasets (run_id, dataset_id) VALUES (1, :id), (2, :id)"), {"id": i})
    engine.dispose()
    with Store(url) as store:
        spec = pretrain.PretrainSpec("tarp-bc", suite="dmc", overrides=TINY_PRETRAIN, workspace=tmp_path)
        key = pretrain.key(spec, store)
        assert store.get_run(1).key == store.get_run(2).key == key
        assert store.find_by_key(key).id == 1
        assert store.find_by_key(key, ("interrupted", "failed")).id == 2
        assert store.find_by_key("no such key") is None


def _lay_out_again(path) -> None:
    """Rewrite an HDF5 dataset with the same content in other bytes (its episodes written last to first),
    as a collection made again does (its LZF-compressed frames come out in other bytes)."""
    import h5py

    other = path.with_name(path.name + ".relaid")
    with h5py.File(path, "r") as source, h5py.File(other, "w") as dest:
        dest.attrs.update(source.attrs)
        for name in sorted(source, reverse=True):
            source.copy(source[name], dest, name=name)
    os.replace(other, path)


def test_keys_name_a_dataset_by_its_collection_and_an_encoder_by_its_runs_key(tmp_path, url):
    """Migration 0006 and what it keys: a pretraining on data collected again in other bytes, and made again
    under a new id, has the key of the first, so the first one's transfers are still found."""
    from alembic import command

    from tarp_core.data.hdf5 import dataset_checksum

    collect_spec = collect.CollectSpec("dmc", ("stand",), episodes=2, max_steps=12, reuse=True, workspace=tmp_path)
    with Store(url) as store:
        [collected] = collect.run(collect_spec, store)
        data = (str(collected.result.path),)
        made = pretrain.run(pretrain.PretrainSpec("tarp-bc", suite="dmc", data=data, overrides=TINY_PRETRAIN,
                                                  workspace=tmp_path), store)
        spec = transfer.TransferSpec("dmc", str(made.run_id), task="run", seeds=(0,), overrides=TINY_SAC,
                                     distractors="none", reuse=True, workspace=tmp_path)
        [moved] = transfer.run(spec, store)
        keys = {i: store.get_run(i).key for i in (made.run_id, moved.run_id)}
        checkpoint = store.get_run(made.run_id).checkpoint_path
    engine = store_engine.create_store_engine(url)
    with engine.begin() as conn:
        command.downgrade(store_engine._alembic_config(conn), "0005")  # 0005: the file's bytes, the run's id
        old = dict(conn.execute(text("SELECT id, key FROM runs")).all())
    engine.dispose()
    assert all(old[i] != keys[i] for i in keys)
    with Store(url) as store:  # upgraded to head on open
        assert {i: store.get_run(i).key for i in keys} == keys
        before = dataset_checksum(data[0])
        os.remove(data[0])
        os.remove(checkpoint)  # the workspace is lost
        [again] = collect.run(collect_spec, store)
        assert again.status == "done" and again.run_id != collected.run_id
        _lay_out_again(collected.result.path)
        record = store.get_dataset(data[0])
        store.register_dataset(data[0], record.suite, record.task, record.policy, record.episodes, record.steps,
                               os.path.getsize(data[0]), dataset_checksum(data[0]), collect_run_id=again.run_id)
        assert store.get_dataset(data[0]).checksum != before
        remade = pretrain.run(pretrain.PretrainSpec("tarp-bc", suite="dmc", data=data, overrides=TINY_PRETRAIN,
                                                    reuse=True, workspace=tmp_path), store)
        assert remade.status == "done" and remade.run_id != made.run_id
        assert store.get_run(remade.run_id).key == keys[made.run_id]
        [found] = transfer.run(replace(spec, encoder=str(remade.run_id)), store)
        assert (found.status, found.run_id) == ("reused", moved.run_id)
        assert store.get_run(found.run_id).key == keys[moved.run_id]


def test_a_recipe_reuses_runs_by_key_and_lost_files_that_nothing_still_to_do_needs(tmp_path):
    """Files lost under runs whose every dependent is done are not made again (a study restored elsewhere
    would remake hours of pretraining for nothing); test_a_study_store_continues_in_an_empty_workspace
    makes again the ones an unfinished run needs."""
    from tarp_core.recipes import load_recipe, run_recipe

    path = tmp_path / "study.toml"
    path.write_text(walker_recipe(["tarp-bc"], ["pretrained"]))
    store = Store(f"sqlite:///{tmp_path}/runs.db")
    first = run_recipe(load_recipe(str(path)), "tiny", store, root=tmp_path)
    assert not first.failed and {j.status for j in first.jobs} == {"done"}
    second = run_recipe(load_recipe(str(path)), "tiny", store, root=tmp_path)
    assert {j.status for j in second.jobs} == {"reused"}
    assert [j.run_id for j in second.jobs] == [j.run_id for j in first.jobs]

    pretrained = next(j for j in first.jobs if j.stage == "pretrain")
    os.remove(store.get_run(pretrained.run_id).checkpoint_path)  # the encoder file is gone from this machine
    data = next(j for j in first.jobs if j.stage == "collect")
    os.remove(data.output)  # and one dataset
    runs = len(store.list_runs())
    third = run_recipe(load_recipe(str(path)), "tiny", store, root=tmp_path)
    assert not third.failed and {j.status for j in third.jobs} == {"reused"}
    assert [j.run_id for j in third.jobs] == [j.run_id for j in first.jobs]
    assert len(store.list_runs()) == runs and not os.path.exists(data.output)  # nothing made again


PROBED = """
[probe]
encoders = ["pretrained"]
targets = ["state"]
data = "expert"
"""


def test_a_study_store_continues_in_an_empty_workspace(tmp_path):
    """A study's store copied to a machine without its files (docs/studies/), continued there in another
    folder: the recipe makes the data and encoders again, keeps every finished transfer and probe, and
    an unfinished transfer of a lost encoder continues on the one made again."""
    from tarp_core.encoders import load_encoder
    from tarp_core.recipes import load_recipe, run_recipe
    from tarp_core.store.backup import backup_sqlite_store

    path = tmp_path / "study.toml"
    path.write_text(walker_recipe(["tarp-bc"], ["pretrained"], scales=PROBED))
    root = tmp_path / "study"
    with Store(f"sqlite:///{tmp_path}/runs.db") as store:
        first = run_recipe(load_recipe(str(path)), "tiny", store, root=root)
        assert not first.failed
        done = {j.key: j.run_id for j in first.jobs if j.stage in ("transfer", "probe")}
        assert {j.stage for j in first.jobs if j.key in done} == {"transfer", "probe"}
        unfinished = next(j.run_id for j in first.jobs if j.stage == "transfer")
    copy = backup_sqlite_store(f"sqlite:///{tmp_path}/runs.db", tmp_path / "copy.db")
    shutil.rmtree(root)  # datasets and checkpoints stay behind; the store copy travels
    root = tmp_path / "elsewhere"
    with Store(f"sqlite:///{copy}") as store:
        with store._writer.begin() as conn:  # one transfer was cut off: its process died mid-run
            conn.execute(text("UPDATE runs SET status = 'interrupted' WHERE id = :id"), {"id": unfinished})
            conn.execute(text("DELETE FROM metrics WHERE run_id = :id"), {"id": unfinished})
        again = run_recipe(load_recipe(str(path)), "tiny", store, root=root)
        assert not again.failed
        status = {j.key: (j.status, j.run_id) for j in again.jobs}
        assert {j.stage: j.status for j in again.jobs if j.stage in ("collect", "pretrain")} == {
            "collect": "done", "pretrain": "done"}
        assert {k: status[k] for k in done} == {
            k: ("done" if v == unfinished else "reused", v) for k, v in done.items()}  # same runs
        assert store.get_run(unfinished).status == "completed"
        assert store.metrics(unfinished, "eval/return")  # its curve, made on the new encoder
        old_encoder = store.get_run(unfinished).parent_id
        remade = next(j.run_id for j in again.jobs if j.stage == "pretrain")
        assert old_encoder != remade  # the old id still loads: the encoder made again
        assert load_encoder(str(old_encoder), store)[1]["run_id"] == remade
