"""Transfer runs record a learning curve in the store; bad encoders are refused before a run starts."""

import pytest
import torch

from tarp_core.encoders import save_encoder
from tarp_core.errors import BadInput
from tarp_core.nets import ConvEncoder
from tarp_core.runs.transfer import TransferSpec, run
from tarp_core.runs.transfer.learners import checkpoint_folder
from tarp_core.store import Store
from tarp_core.encoders import load_weights

from helpers import one_thread, pretrain_squares  # noqa: F401 - fixture

TINY = {"steps": 300, "sac.initial_steps": 100, "eval_every": 150, "eval_episodes": 1, "sac.hidden": 32,
        "sac.batch_size": 16, "eval_episode_steps": 20}


@pytest.fixture
def store(tmp_path):
    return Store(f"sqlite:///{tmp_path}/runs.db")


def transfer(store, workspace, source, task="run", seed=0, distractors="none", overrides=TINY, **spec) -> int:
    """One seed's transfer through the run layer (the SAC preset at size small with `overrides`)."""
    [outcome] = run(TransferSpec("dmc", source, task=task, seeds=(seed,), distractors=distractors,
                                 overrides=overrides, workspace=workspace, **spec), store)
    return outcome.run_id


@pytest.mark.parametrize("source", ["oracle", "scratch"])
def test_baseline_transfer_records_a_curve(store, tmp_path, source):
    run_id = transfer(store, tmp_path, source)
    record = store.get_run(run_id)
    assert record.status == "completed" and record.method == source and record.kind == "transfer"
    steps, values = store.metric_series([run_id], "eval/return")[run_id]
    assert list(steps) == [0, 150, 300]
    assert record.config["representation"] == ("oracle" if source == "oracle" else "trained")
    assert (checkpoint_folder(tmp_path / "checkpoints", store, run_id) / "agent.pt").is_file()


def test_frozen_encoder_features_fill_the_replay(store, tmp_path):
    torch.manual_seed(0)
    path = save_encoder(tmp_path / "enc" / "encoder.pt", ConvEncoder(), method="atc", run_id=None)
    data = pretrain_squares(tmp_path)  # the frames its features are standardised on (it has no pretrain run here)
    run_id = transfer(store, tmp_path, str(path), seed=1, distractors="noise", features_data=(str(data),))
    record = store.get_run(run_id)
    assert record.method == "atc" and record.config["representation"] == "frozen" and record.status == "completed"
    assert record.config["features"] == "standardised"
    assert sorted(d.path for d in store.run_datasets(run_id)) == sorted(str(p) for p in data.iterdir())
    agent = load_weights(checkpoint_folder(tmp_path / "checkpoints", store, run_id) / "agent.pt")
    assert not any(k.startswith("encoder") for k in agent["sac"])  # features replayed; encoder not in the agent


def test_mismatched_encoder_is_refused_with_its_spec(store, tmp_path):
    path = save_encoder(tmp_path / "enc128.pt", ConvEncoder(image_size=128), method="tarp-bc", run_id=None)
    with pytest.raises(BadInput, match="128x128"):
        transfer(store, tmp_path, str(path), distractors="images")
    assert store.list_runs(kind="transfer") == []


def test_unknown_task_and_missing_run_are_bad_input(store, tmp_path):
    with pytest.raises(BadInput, match="accepted: stand, walk, walk_back, run"):
        transfer(store, tmp_path, "oracle", task="jump", overrides={})
    with pytest.raises(BadInput, match="no run with id 99"):
        transfer(store, tmp_path, "99", overrides={})


def test_cli_runs_one_run_per_seed_and_prints_json(tmp_path):
    import json
    import os
    import subprocess
    import sys

    result = subprocess.run(
        [sys.executable, "-m", "tarp_cli", "--db", f"sqlite:///{tmp_path}/runs.db", "transfer", "--env", "dmc",
         "--task", "run", "--encoder", "oracle", "--steps", "200", "--seeds", "0,1", "--set", "sac.initial_steps=100",
         "--set", "eval_every=100", "--set", "eval_episodes=1", "--set", "sac.batch_size=16", "--json"],
        cwd=tmp_path, env=dict(os.environ, MUJOCO_GL="egl"), capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr
    runs = json.loads(result.stdout)
    assert [r["seed"] for r in runs] == [0, 1] and len({r["run_id"] for r in runs}) == 2
    store = Store(f"sqlite:///{tmp_path}/runs.db")
    for r in runs:
        record = store.get_run(r["run_id"])
        assert record.config["sac.batch_size"] == 16 and record.config["steps"] == 200  # overrides recorded


@pytest.mark.parametrize("source", ["scratch", "oracle"])
def test_the_same_transfer_twice_gives_the_same_rows(tmp_path, source, one_thread):  # noqa: F811
    """Same command, same seed, same CPU: the same evaluation at step 0 (the scratch encoder and the
    warm-up actions are seeded) and the same metric rows throughout, in two stores."""
    rows = []
    for name in ("a", "b"):
        store = Store(f"sqlite:///{tmp_path}/{name}.db")
        run_id = transfer(store, tmp_path / name, source, seed=3, distractors="images")
        rows.append(sorted((m.step, m.key, m.value) for m in store.metrics(run_id)))
    assert rows[0] == rows[1] and len(rows[0]) >= 3
