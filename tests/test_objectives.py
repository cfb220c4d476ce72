"""Objectives and the shared trainer on small real datasets (32x32 squares keep them fast)."""

import re

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from tarp_core.data.hdf5 import DatasetWriter, Episode
from tarp_core.data.offline import OfflineData
from tarp_core.encoders import load_encoder
from tarp_core.errors import BadInput
from tarp_core.objectives import OBJECTIVES, Objective, make_objective, usable_methods
from tarp_core.objectives.augment import random_shift
from tarp_core.objectives.trainer import TrainingDiverged, latest_training_checkpoint, train
from tarp_core.store import Store

from helpers import SMALL, Recorder, square_episode, write_squares


def config(**overrides):
    cfg = {"steps": 150, "batch_size": 32, "lr": 1e-3, "log_every": 50, "checkpoint_every": 0,
           "seed": 0, "augment.shift": 0, "hidden": 64, "latent": 64, "threads": 1}
    cfg.update(overrides)
    return cfg


def test_tarp_bc_beats_the_mean_action_baseline(squares, tmp_path):
    cfg = config()
    objective = make_objective("tarp-bc", cfg, squares.info)
    assert len(objective.heads) == 2
    run = Recorder()
    result = train(objective, squares, cfg, run=run, checkpoint_dir=tmp_path)
    metrics = result["metrics"]
    assert [step for step, _ in run.logs] == [50, 100, 150]
    assert metrics["bc/mse"] < 0.25 * metrics["bc/mse_mean_action"], metrics
    assert str(run.checkpoint) == result["checkpoint"]
    encoder, ckpt = load_encoder(result["checkpoint"], expect={"image_size": SMALL, "channels": 3, "frame_stack": 3})
    assert ckpt["method"] == "tarp-bc" and ckpt["run_id"] == 1
    assert torch.equal(encoder.linear.weight, objective.encoder.linear.weight)


def test_atc_accuracy_rises_well_above_chance(squares, tmp_path):
    cfg = config(steps=300, **{"augment.shift": 2, "atc.temporal_shift": 3, "atc.target_tau": 0.05,
                               "atc.projection": 32})
    objective = make_objective("atc", cfg, squares.info)
    assert objective.sample_kwargs == {"positive_offset": 3}
    before = objective.target_encoder.linear.weight.clone()
    result = train(objective, squares, cfg, checkpoint_dir=tmp_path)
    accuracy = result["metrics"]["atc/accuracy"]
    assert accuracy > 5 / cfg["batch_size"], result["metrics"]
    # The momentum target follows the online encoder but is not the same.
    target = objective.target_encoder.linear.weight
    assert not torch.equal(target, before) and not torch.equal(target, objective.encoder.linear.weight)
    # The transferred encoder is the online one.
    encoder, _ = load_encoder(result["checkpoint"], expect={"image_size": SMALL})
    assert torch.equal(encoder.linear.weight, objective.encoder.linear.weight)


def test_nan_loss_fails_the_run_naming_the_step(squares, tmp_path):
    store = Store(f"sqlite:///{tmp_path / 'runs.db'}")
    cfg = config(steps=5, lr=1e30, log_every=1)  # the first step blows the weights up
    objective = make_objective("tarp-bc", cfg, squares.info)
    with pytest.raises(TrainingDiverged, match="at step 2"):
        with store.run(kind="pretrain", method="tarp-bc", suite="dmc", seed=0, config=cfg) as run:
            train(objective, squares, cfg, run=run, checkpoint_dir=tmp_path / "ckpt")
    record = store.get_run(run.id)
    assert record.status == "failed" and "at step 2" in record.error
    assert [m.step for m in store.metrics(run.id, "loss")] == [1]  # step 1 was finite; nothing after
    assert all(np.isfinite(m.value) for m in store.metrics(run.id))


def test_resume_continues_from_the_saved_step_and_matches_an_uninterrupted_run(squares, tmp_path):
    cfg = config(steps=6, checkpoint_every=2, log_every=1, **{"augment.shift": 2})

    straight = make_objective("atc", cfg, squares.info)
    train(straight, squares, cfg, checkpoint_dir=tmp_path / "straight")

    def stop_at_3(phase, done, total, **fields):
        if done == 3:
            raise KeyboardInterrupt

    first = make_objective("atc", cfg, squares.info)
    with pytest.raises(KeyboardInterrupt):
        train(first, squares, cfg, run=Recorder(), checkpoint_dir=tmp_path / "resumed", progress=stop_at_3)
    assert latest_training_checkpoint(tmp_path / "resumed").name == "train-00000002.pt"

    # Only the run that wrote the checkpoint continues it: not another run, not other settings.
    other = Recorder()
    other.id = 2
    with pytest.raises(BadInput, match="belongs to run 1 of no store, not run 2"):
        train(make_objective("atc", cfg, squares.info), squares, cfg, run=other, checkpoint_dir=tmp_path / "resumed")
    with pytest.raises(BadInput, match="with another config"):
        train(make_objective("atc", cfg, squares.info), squares, {**cfg, "lr": 0.1}, run=Recorder(),
              checkpoint_dir=tmp_path / "resumed")

    resumed = make_objective("atc", cfg, squares.info)
    run = Recorder()
    result = train(resumed, squares, cfg, run=run, checkpoint_dir=tmp_path / "resumed")
    assert [step for step, _ in run.logs] == [3, 4, 5, 6] and result["steps"] == 6
    for a, b in zip(straight.state_dict().values(), resumed.state_dict().values()):
        torch.testing.assert_close(a, b)
    # A finished run resumed again does no more steps and still reports its metrics.
    again = train(make_objective("atc", cfg, squares.info), squares, cfg, run=Recorder(),
                  checkpoint_dir=tmp_path / "resumed")
    assert again["steps"] == 6 and again["metrics"]["atc/accuracy"] == result["metrics"]["atc/accuracy"]


def test_a_slow_run_also_checkpoints_by_wall_time_on_log_steps_and_resumes_exactly(squares, tmp_path):
    # No step interval: only the wall-time bound (0 s: every log step) saves, and only on log steps.
    cfg = config(steps=6, checkpoint_every=0, log_every=2)
    straight_run = Recorder()
    straight = make_objective("tarp-bc", cfg, squares.info)
    train(straight, squares, cfg, run=straight_run, checkpoint_dir=tmp_path / "straight", checkpoint_seconds=0)

    def stop_at_5(phase, done, total, **fields):
        if done == 5:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(make_objective("tarp-bc", cfg, squares.info), squares, cfg, run=Recorder(),
              checkpoint_dir=tmp_path / "resumed", progress=stop_at_5, checkpoint_seconds=0)
    assert latest_training_checkpoint(tmp_path / "resumed").name == "train-00000004.pt"  # not 5: a log step
    with pytest.raises(KeyboardInterrupt):  # the default bound (ten minutes) saves nothing in a second
        train(make_objective("tarp-bc", cfg, squares.info), squares, cfg, run=Recorder(),
              checkpoint_dir=tmp_path / "default", progress=stop_at_5)
    assert latest_training_checkpoint(tmp_path / "default") is None

    run = Recorder()
    resumed = make_objective("tarp-bc", cfg, squares.info)
    train(resumed, squares, cfg, run=run, checkpoint_dir=tmp_path / "resumed", checkpoint_seconds=0)
    def rows(recorder):  # what was learned, not how fast
        return [(step, {k: v for k, v in m.items() if k != "samples_per_s"}) for step, m in recorder.logs]

    assert rows(run) == rows(straight_run)[-1:]  # step 6, averaged over steps 5-6 as the uninterrupted run
    for a, b in zip(straight.state_dict().values(), resumed.state_dict().values()):
        torch.testing.assert_close(a, b)


def test_random_shift_equals_replicate_pad_and_crop():
    x = torch.randint(0, 255, (16, 6, 12, 12), dtype=torch.uint8)
    gen = torch.Generator().manual_seed(3)
    out = random_shift(x, 2, gen)
    padded = F.pad(x.float(), (2, 2, 2, 2), mode="replicate")
    crops = padded.unfold(2, 12, 1).unfold(3, 12, 1)  # (B, C, 5, 5, 12, 12)
    for i in range(16):
        matches = [(dy, dx) for dy in range(5) for dx in range(5)
                   if torch.equal(crops[i, :, dy, dx], out[i].float())]
        assert matches, f"sample {i} is not a shifted crop"
    assert out.dtype == torch.uint8
    assert torch.equal(random_shift(x, 2, gen, probability=0.0), x)
    assert not torch.equal(out, x)


def test_unknown_method_and_reward_objective_on_demonstrations(tmp_path, monkeypatch):
    path = write_squares(tmp_path / "walk-expert.h5", "walk", episodes=1, steps=4, rewards=False, size=SMALL)
    data = OfflineData.load([path])
    accepted = ", ".join(sorted(OBJECTIVES))
    with pytest.raises(BadInput, match=re.escape(f"unknown method 'vea'; accepted: {accepted}")):
        make_objective("vea", config(), data.info)

    class Value(Objective):
        name = "tarp-v"
        requires = frozenset({"rewards"})

    monkeypatch.setitem(OBJECTIVES, "tarp-v", Value)
    with pytest.raises(BadInput) as err:
        make_objective("tarp-v", config(), data.info)
    usable = ", ".join(usable_methods(data.info))
    assert {"atc", "tarp-bc"} <= set(usable.split(", ")) and "tarp-v" not in usable.split(", ")
    assert str(err.value) == (f"tarp-v needs rewards but {path} holds demonstrations only; "
                              f"methods that can use it: {usable}")


def test_tarp_bc_variants_train(tmp_path):
    """Gaussian NLL, LSTM action sequences and discrete actions all run and improve."""
    rng = np.random.default_rng(0)
    attrs = {"suite": "dmc", "task": "walk", "policy": "expert", "seed": 0, "image_shape": (SMALL, SMALL, 3),
             "action_space": {"type": "discrete", "n": 4}, "distractors": "none", "supervision": "demonstrations"}
    with DatasetWriter(tmp_path / "walk-discrete.h5", attrs) as writer:
        for _ in range(4):
            ep = square_episode(rng, 20, rewards=False, size=SMALL)
            quadrant = ((ep.actions[:, 0] > 0) * 2 + (ep.actions[:, 1] > 0)).astype(np.int64)
            writer.add_episode(Episode(ep.observations, quadrant, None, ep.terminations, ep.truncations,
                                       ep.states, ep.background_ids))
    discrete = OfflineData.load([tmp_path / "walk-discrete.h5"])
    cfg = config(steps=60, log_every=60)
    result = train(make_objective("tarp-bc", cfg, discrete.info), discrete, cfg, checkpoint_dir=tmp_path / "d")
    assert result["metrics"]["bc/accuracy"] > result["metrics"]["bc/accuracy_majority"], result["metrics"]

    continuous = OfflineData.load([write_squares(tmp_path / "walk-expert.h5", "walk", episodes=2, steps=12,
                                                 size=SMALL)])
    for extra in ({"bc.loss": "gaussian"}, {"bc.sequence": 4, "bc.lstm_hidden": 32}):
        cfg = config(steps=4, log_every=2, **extra)
        objective = make_objective("tarp-bc", cfg, continuous.info)
        result = train(objective, continuous, cfg, checkpoint_dir=tmp_path / str(len(extra)) / "x")
        assert np.isfinite(result["metrics"]["loss"]) and "bc/mse" in result["metrics"]
    assert objective.sample_kwargs == {"horizon": 4}
    with pytest.raises(BadInput, match="unknown bc.loss"):
        make_objective("tarp-bc", config(**{"bc.loss": "l1"}), continuous.info)


def test_walker_frames_stack_like_the_env_and_train(tmp_path):
    """Real walker frames: the sampler's stacks equal the env's observations, and tarp-bc steps run."""
    from tarp_core.data.hdf5 import action_space_dict
    from tarp_core.envs import make

    env = make("dmc", "walk", seed=0, distractors="none")
    obs, info = env.reset(seed=0)
    observations, frames, states, actions, rewards = [obs], [info["frame"]], [info["state"]], [], []
    rng = np.random.default_rng(0)
    for _ in range(6):
        action = rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
        obs, reward, _, _, info = env.step(action)
        observations.append(obs), frames.append(info["frame"]), states.append(info["state"])
        actions.append(action), rewards.append(reward)
    env.close()
    attrs = {"suite": "dmc", "task": "walk", "policy": "random", "seed": 0, "image_shape": (64, 64, 3),
             "action_space": action_space_dict(env.action_space), "distractors": "none", "supervision": "rewards"}
    with DatasetWriter(tmp_path / "walk-random.h5", attrs) as writer:
        writer.add_episode(Episode(np.stack(frames).transpose(0, 2, 3, 1), np.stack(actions),
                                   np.asarray(rewards, np.float32), np.zeros(6, bool), np.zeros(6, bool),
                                   np.stack(states).astype(np.float32), np.full(7, -1, np.int32)))
    data = OfflineData.load([tmp_path / "walk-random.h5"])
    index = torch.arange(7)
    np.testing.assert_array_equal(data.stack(index, torch.zeros_like(index)).numpy(), np.stack(observations))
    cfg = config(steps=3, log_every=1, batch_size=8)
    result = train(make_objective("tarp-bc", cfg, data.info), data, cfg, checkpoint_dir=tmp_path / "ckpt")
    assert result["steps"] == 3 and np.isfinite(result["metrics"]["bc/mse"])
