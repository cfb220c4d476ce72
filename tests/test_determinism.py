"""The same command with the same seed on the same CPU gives the same numbers (issue 13, item 7):
collect (the same frames and actions whatever the worker count), pretrain (the same weights, also
across an interruption) and probe (the same score); runs record whether torch could promise it."""

import numpy as np
import pytest
import torch

from helpers import SMALL, Recorder, one_thread, write_squares  # noqa: F401
from tarp_core.objectives import pretrain_config
from tarp_core.data.hdf5 import open_dataset
from tarp_core.data.offline import OfflineData
from tarp_core.objectives import OBJECTIVES, make_objective
from tarp_core.objectives.trainer import train
from tarp_core.runs.pretrain import PretrainSpec
from tarp_core.runs.pretrain import run as pretrain_run
from tarp_core.runs.collect import collect
from tarp_core.store import Store

STEPS = 6


@pytest.fixture(autouse=True)
def _one_thread(one_thread):
    yield


def same_episodes(a, b):
    with open_dataset(a) as x, open_dataset(b) as y:
        assert x.num_episodes == y.num_episodes > 0
        for ex, ey in zip(x.episodes(), y.episodes()):
            for name in ("observations", "actions", "rewards", "states", "background_ids"):
                np.testing.assert_array_equal(getattr(ex, name), getattr(ey, name), err_msg=name)


@pytest.mark.parametrize("policy", ["expert", "noisy:0.3"])
def test_collect_twice_and_with_two_workers_gives_the_same_frames_and_actions(tmp_path, policy):
    runs = [collect("dmc", "walk", policy, 3, out_dir=tmp_path / name, seed=7, workers=workers, max_steps=STEPS)
            for name, workers in (("first", 1), ("second", 1), ("two-workers", 2))]
    same_episodes(runs[0], runs[1])
    same_episodes(runs[0], runs[2])


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    folder = tmp_path_factory.mktemp("det")
    files = [write_squares(folder / f"{task}-expert.h5", task, episodes=2, steps=10, seed=i, size=SMALL)
             for i, task in enumerate(("walk", "walk_back"))]
    return OfflineData.load(files, gamma=0.4)


def same_weights(a, b):
    for (name, x), y in zip(a.state_dict().items(), b.state_dict().values()):
        if torch.is_tensor(x):
            assert torch.equal(x, y), name


@pytest.mark.parametrize("method", sorted(OBJECTIVES))
def test_pretrain_twice_and_across_an_interruption_gives_the_same_weights(data, tmp_path, method):
    """Every objective; several draw noise from torch's global RNG (reparameterisation, random actions,
    pairings), which the trainer seeds from the run's seed."""
    cfg = pretrain_config(method, "dmc", {"steps": 6, "batch_size": 8, "log_every": 1, "checkpoint_every": 2,
                                          "latent": 32, "hidden": 32, "threads": 1, "augment.shift": 2})
    cfg.update({"pred.horizon": 2, "pred.z": 4, "pred.rnn_hidden": 16, "bisim.embedding": 8,
                "policy.hidden": 32, "bc.lstm_hidden": 16})
    torch.manual_seed(123)  # the caller's RNG state must not matter
    first = make_objective(method, cfg, data.info)
    result = train(first, data, cfg, run=Recorder(), checkpoint_dir=tmp_path / "first")
    assert result["determinism"] == "exact (cpu, 1 thread)"
    torch.manual_seed(456)
    second = make_objective(method, cfg, data.info)
    train(second, data, cfg, run=Recorder(), checkpoint_dir=tmp_path / "second")
    same_weights(first, second)

    def stop_at_3(phase, done, total, **fields):
        if done == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(make_objective(method, cfg, data.info), data, cfg, run=Recorder(), checkpoint_dir=tmp_path / "r",
              progress=stop_at_3)
    resumed = make_objective(method, cfg, data.info)
    train(resumed, data, cfg, run=Recorder(), checkpoint_dir=tmp_path / "r")
    same_weights(first, resumed)


def test_pretrain_runs_in_two_stores_write_the_same_encoder_and_the_same_metrics(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    files = [write_squares(tmp_path / f"{t}-expert.h5", t, episodes=2, steps=10, seed=i, size=64)
             for i, t in enumerate(("stand", "walk"))]
    overrides = {"steps": 4, "batch_size": 8, "log_every": 1, "latent": 32, "threads": 1}
    out = []
    for name in ("a", "b"):
        store = Store(f"sqlite:///{tmp_path / name}.db")
        spec = PretrainSpec("vae", data=tuple(files), overrides=overrides, out=str(tmp_path / f"ckpt-{name}"),
                            workspace=str(tmp_path))
        result = pretrain_run(spec, store).result
        rows = [(m.step, m.key, m.value) for m in store.metrics(result["run_id"]) if m.key != "samples_per_s"]
        assert store.run_tags(result["run_id"])["determinism"] == ["exact (cpu, 1 thread)"]
        out.append((torch.load(result["checkpoint"], weights_only=True)["encoder"], rows))
    (a, rows_a), (b, rows_b) = out
    assert rows_a == rows_b and len(rows_a) > 0
    for key in a:
        assert torch.equal(a[key], b[key]), key


def test_probe_twice_gives_the_same_score(tmp_path):
    from tarp_core.analysis import probe_summary
    from tarp_core.runs.probe import ProbeSpec
    from tarp_core.runs.probe import run as probe_run

    files = [write_squares(tmp_path / "walk-expert.h5", "walk", episodes=5, steps=10, seed=3, size=64)]
    store = Store(f"sqlite:///{tmp_path / 'runs.db'}")
    scores = []
    for _ in range(2):
        spec = ProbeSpec("scratch", "state", data=tuple(files), overrides={"log_every": 10, "steps": 30},
                         workspace=str(tmp_path))
        run_id = probe_run(spec, store).run_id
        scores.append(probe_summary(store, run_id)["metrics"])
        assert store.run_tags(run_id)["determinism"] == ["exact (cpu, 1 thread)"]
    assert scores[0] == scores[1] and "probe/state_mse" in scores[0]
