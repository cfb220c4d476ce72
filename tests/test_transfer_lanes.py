"""A transfer's seeds in lanes (issue 37): processes side by side by default on a CPU, the same rows as one batch."""

import json

import numpy as np
import pytest
import torch

from tarp_core.encoders import save_encoder
from tarp_core.nets import ConvEncoder
from tarp_core.runs.transfer import TransferSpec
from tarp_core.runs.transfer.lanes import default_lanes, lane_seeds, run_in_lanes
from tarp_core.store import Store

from helpers import one_thread, run_tarp  # noqa: F401 - fixture

TINY = {"steps": 240, "sac.initial_steps": 80, "eval_every": 120, "eval_episodes": 1, "sac.hidden": 32,
        "sac.batch_size": 16, "eval_episode_steps": 20, "episode_steps": 40, "log_every": 10}


def encoder(tmp_path) -> str:
    torch.manual_seed(0)
    return str(save_encoder(tmp_path / "atc.pt", ConvEncoder(), method="atc"))


def test_seeds_split_into_even_contiguous_lanes_and_the_default_follows_the_free_cores():
    assert lane_seeds((0, 1, 2, 3, 4), 2) == [(0, 1, 2), (3, 4)]
    assert lane_seeds((0, 1), 8) == [(0,), (1,)]
    spec = TransferSpec("dmc", "oracle", seeds=(0, 1, 2, 3), device="cpu")
    assert default_lanes(spec, cores=2) == 2 and default_lanes(spec, cores=1) == 1
    assert default_lanes(TransferSpec("dmc", "oracle", seeds=(5,), device="cpu"), cores=2) == 1


def test_two_lanes_give_the_rows_of_one_batch(tmp_path, one_thread):  # noqa: F811
    path = encoder(tmp_path)
    curves = {}
    for lanes in (1, 2):
        store = Store(f"sqlite:///{tmp_path}/lanes-{lanes}.db")
        spec = TransferSpec("dmc", path, task="run", seeds=(0, 1), distractors="none", overrides=TINY, features="raw",
                            workspace=str(tmp_path / f"w{lanes}"), threads=1)
        outcomes = run_in_lanes(spec, store, lanes)
        assert [store.get_run(o.run_id).seed for o in outcomes] == [0, 1]
        curves[lanes] = {(store.get_run(o.run_id).seed, key): store.metric_series([o.run_id], key)[o.run_id]
                         for o in outcomes for key in ("eval/return", "sac/critic_loss")}
        assert {store.get_run(o.run_id).config["seed_batch"] for o in outcomes} == {2 if lanes == 1 else 1}
    for name, (steps, values) in curves[1].items():
        assert len(values) >= 2
        # to float rounding: a batched update sums in another order than a one-seed one
        assert np.array_equal(steps, curves[2][name][0]) and np.allclose(values, curves[2][name][1], rtol=1e-5), name


def test_the_cli_runs_lanes_and_refuses_bad_input_before_any_starts(tmp_path):
    path = encoder(tmp_path)
    tiny = [a for k, v in TINY.items() for a in ("--set", f"{k}={v}")]
    done = run_tarp(tmp_path, "transfer", "--env", "dmc", "--encoder", path, "--features", "raw", "--distractors",
                    "none", "--seeds", "0,1", "--lanes", "2", *tiny, "--json", timeout=600)
    assert done.returncode == 0, done.stderr
    assert sorted(r["seed"] for r in json.loads(done.stdout)) == [0, 1]
    bad = run_tarp(tmp_path, "transfer", "--env", "dmc", "--encoder", path, "--features", "whitened", "--seeds",
                   "2,3", "--lanes", "2", timeout=120)
    assert bad.returncode == 2 and "unknown --features 'whitened'" in bad.stderr and "Traceback" not in bad.stderr
    assert len(Store(f"sqlite:///{tmp_path}/runs.db").list_runs(kind="transfer")) == 2  # none of seeds 2, 3
