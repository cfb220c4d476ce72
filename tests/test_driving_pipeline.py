"""The driving suite end to end at tiny scale with the real simulator: expert data of the three
intersection tasks -> TARP-BC (the driving preset's 8-step LSTM action sequences) -> SAC transfer
to the unseen curvy road with the pretrained encoder frozen."""

import json

import numpy as np
import pytest
import torch

from tarp_core.config import sac_config
from tarp_core.objectives import pretrain_config
from tarp_core.data.hdf5 import open_dataset
from tarp_core.encoders import load_encoder
from tarp_core.runs.pretrain import PretrainSpec
from tarp_core.runs.pretrain import run as pretrain_run
from tarp_core.runs.transfer.learners import train_seeds
from tarp_core.runs.collect import collect
from tarp_core.store import Store

from helpers import run_tarp as tarp

TASKS = ("straight", "right_turn", "left_turn")
STEPS = 12  # agent steps per collected episode: longer than the BC sequence of 8
TINY_PRETRAIN = {"steps": 3, "batch_size": 8, "log_every": 1, "checkpoint_every": 3, "threads": 1}
TINY_SAC = {"steps": 200, "sac.initial_steps": 100, "eval_every": 100, "eval_episodes": 1, "sac.hidden": 32,
            "sac.batch_size": 16}


def test_driving_preset_predicts_action_sequences():
    assert pretrain_config("tarp-bc", "driving")["bc.sequence"] == 8


def test_two_collection_workers_write_the_serial_episodes(tmp_path):
    """Spawned workers build the suite and its expert themselves; the episodes must not change."""
    serial = collect("driving", "left_turn", "expert", 2, out_dir=tmp_path / "serial", seed=3,
                     distractors="noise", max_steps=STEPS)
    parallel = collect("driving", "left_turn", "expert", 2, out_dir=tmp_path / "parallel", seed=3,
                       distractors="noise", max_steps=STEPS, workers=2)
    with open_dataset(serial) as a, open_dataset(parallel) as b:
        assert a.num_episodes == b.num_episodes == 2
        for x, y in zip(a.episodes(), b.episodes()):
            for key in ("observations", "actions", "rewards", "states", "background_ids", "successes"):
                assert np.array_equal(getattr(x, key), getattr(y, key)), key


def test_collect_pretrain_transfer_chain(tmp_path, monkeypatch):
    torch.set_num_threads(1)
    monkeypatch.chdir(tmp_path)
    store = Store(f"sqlite:///{tmp_path}/runs.db")
    files = [collect("driving", task, "expert", 2, out_dir=tmp_path / "datasets", seed=i, distractors="noise",
                     max_steps=STEPS, store=store) for i, task in enumerate(TASKS)]
    with open_dataset(files[0]) as ds:
        assert ds.num_episodes == 2 and ds.num_steps == 2 * STEPS
        assert ds.attrs["image_shape"] == (128, 128, 3) and ds.attrs["action_repeat"] == 1

    summary = pretrain_run(PretrainSpec("tarp-bc", data=tuple(str(f) for f in files), overrides=TINY_PRETRAIN,
                                        out=str(tmp_path / "ckpt"), workspace=str(tmp_path)), store).result
    assert summary["suite"] == "driving" and sorted(summary["tasks"]) == sorted(TASKS)
    encoder, checkpoint = load_encoder(summary["checkpoint"], expect={"image_size": 128, "channels": 3,
                                                                      "frame_stack": 3}, env="driving")
    assert checkpoint["method"] == "tarp-bc" and len(encoder.convs) == 10  # five conv layers at 128x128

    [run_id] = train_seeds("driving", "curvy_road", summary["checkpoint"], sac_config("driving", "small", TINY_SAC),
                           [0], distractors="noise", store=store, checkpoint_root=tmp_path / "transfer")
    run = store.get_run(run_id)
    assert run.status == "completed" and run.config["representation"] == "frozen"
    steps, returns = store.metric_series([run_id], "eval/return")[run_id]
    assert list(steps) == [0, 100, 200] and all(r == r for r in returns)  # no NaN


@pytest.mark.slow
def test_cli_chain_with_two_collection_workers(tmp_path):
    done = tarp(tmp_path, "collect", "--env", "driving", "--tasks", "pretrain", "--episodes", "2", "--workers", "2",
                "--max-steps", str(STEPS), "--distractors", "noise", "--json")
    assert done.returncode == 0, done.stderr
    for task in TASKS:
        with open_dataset(tmp_path / "datasets" / "driving" / f"{task}-expert.h5") as ds:
            assert ds.num_episodes == 2 and ds.num_steps == 2 * STEPS
    done = tarp(tmp_path, "pretrain", "--env", "driving", "--method", "tarp-bc", "--steps", "3", "--json",
                "--set", "batch_size=8", "--set", "log_every=1", "--set", "checkpoint_every=3", "--set", "threads=1")
    assert done.returncode == 0, done.stderr
    run_id = json.loads(done.stdout)["run_id"]
    done = tarp(tmp_path, "transfer", "--env", "driving", "--encoder", str(run_id), "--steps", "200", "--size", "small",
                "--distractors", "noise", "--threads", "1", "--json", "--set", "sac.initial_steps=100",
                "--set", "eval_every=100", "--set", "eval_episodes=1", "--set", "sac.hidden=32",
                "--set", "sac.batch_size=16")
    assert done.returncode == 0, done.stderr
    (result,) = json.loads(done.stdout)
    record = Store(f"sqlite:///{tmp_path}/runs.db").get_run(result["run_id"])
    assert record.task == "curvy_road" and record.status == "completed" and record.parent_id == run_id
