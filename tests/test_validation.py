"""Held-out episodes in pretraining: `validation` (a share of each task's episodes) is kept out of training
and the objective's loss on it is logged as val/<metric>, without changing what training computes."""

import json

import numpy as np
import pytest
import torch

from tarp_core.errors import BadInput
from tarp_core.objectives import make_objective
from tarp_core.objectives.trainer import train

from helpers import Recorder, pretrain_squares
from test_pretrain_cli import tarp


def _cfg(**overrides):
    return {"steps": 150, "batch_size": 32, "lr": 1e-3, "log_every": 50, "checkpoint_every": 0, "seed": 0,
            "augment.shift": 2, "hidden": 64, "latent": 64, "threads": 1, "validation_every": 50, **overrides}


def test_each_tasks_episodes_are_split_and_the_frames_are_shared(squares):
    kept, held = squares.holdout(0.34, seed=0)  # 6 episodes a task: 2 held out, 4 kept
    assert (kept.info.episodes, held.info.episodes) == (8, 4)
    assert (kept.info.steps, held.info.steps) == (240, 120) and squares.info.steps == 360
    assert kept.frames.data_ptr() == held.frames.data_ptr() == squares.frames.data_ptr()
    held_starts = set(held.episode_frames[:, 0].tolist())
    assert held_starts.isdisjoint(kept.episode_frames[:, 0].tolist())
    for part, inside in ((held, True), (kept, False)):
        for task in range(squares.info.num_tasks):  # each task on both sides
            assert (part.step_arrays["task"] == task).sum() > 0
        steps = part.draw_steps(256, torch.Generator().manual_seed(1))
        firsts = part.step_arrays["first"][steps].tolist()
        assert all((first in held_starts) == inside for first in firsts)
    again, _ = squares.holdout(0.34, seed=0)
    other, _ = squares.holdout(0.34, seed=1)
    assert np.array_equal(again.episode_frames, kept.episode_frames)
    assert not np.array_equal(other.episode_frames, kept.episode_frames)
    with pytest.raises(BadInput, match="leaves none to train on"):
        squares.holdout(0.95, seed=0)


@pytest.mark.parametrize("method", ["tarp-bc", "vae"])  # vae draws noise and steps its KL weight in training
def test_held_out_losses_are_logged_and_training_computes_the_same_weights(squares, tmp_path, method):
    cfg = _cfg()
    kept, held = squares.holdout(0.34, seed=0)
    with_validation, without = (make_objective(method, cfg, squares.info) for _ in range(2))
    run = Recorder()
    result = train(with_validation, kept, cfg, run=run, checkpoint_dir=tmp_path / "a", held_out=held)
    plain = train(without, kept, cfg, checkpoint_dir=tmp_path / "b")
    for a, b in zip(with_validation.state_dict().values(), without.state_dict().values()):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    validations = [(step, m) for step, m in run.logs if "val/loss" in m]
    assert [step for step, _ in validations] == [50, 100, 150]
    if method == "tarp-bc":
        assert set(validations[0][1]) == {"val/loss", "val/bc/mse", "val/bc/mse_mean_action"}
    assert result["validation"] == validations[-1][1] and plain["validation"] == {}
    first, last = validations[0][1]["val/loss"], validations[-1][1]["val/loss"]
    assert last < first  # held-out squares follow the same rule: the loss falls there too
    assert with_validation.training  # back in training mode after each validation


def test_the_cli_holds_out_episodes_and_refuses_a_share_that_leaves_none(tmp_path):
    pretrain_squares(tmp_path)  # 2 episodes of each of 3 tasks
    tiny = ["--set", "batch_size=8", "--set", "log_every=2", "--set", "checkpoint_every=0"]
    done = tarp(tmp_path, "pretrain", "--method", "tarp-bc", "--steps", "4", "--json", "--set", "validation=0.5",
                "--set", "validation_every=2", *tiny)
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary["validation_episodes"] == 3 and set(summary["validation"]) >= {"val/loss", "val/bc/mse"}
    from tarp_core.store import Store

    store = Store(f"sqlite:///{tmp_path / 'runs.db'}")
    assert [m.step for m in store.metrics(summary["run_id"], "val/loss")] == [2, 4]
    refused = tarp(tmp_path, "pretrain", "--method", "tarp-bc", "--steps", "4", "--set", "validation=0.9", *tiny)
    assert refused.returncode == 2 and "leaves none to train on" in refused.stderr, refused.stderr
    assert len(store.list_runs(kind="pretrain")) == 1  # refused before a run started
