"""Frozen features reach the learner standardised by default (issue 33): statistics over a seeded sample of
the encoder's own pretraining frames, so an encoder's output scale and offset do not decide its transfer."""

import numpy as np
import pytest
import torch

from tarp_core.data.frame_sample import sample_stacks
from tarp_core.data.offline import OfflineData
from tarp_core.encoders import save_encoder
from tarp_core.errors import BadInput
from tarp_core.nets import ConvEncoder
from tarp_core.nets.standardised import FLOOR, FeatureStatistics
from tarp_core.runs.transfer import TransferSpec, keys, run
from tarp_core.store import Store

from helpers import one_thread, pretrain_squares, run_tarp, write_squares  # noqa: F401 - fixture

TINY = {"steps": 240, "sac.initial_steps": 80, "eval_every": 120, "eval_episodes": 1, "sac.hidden": 32,
        "sac.batch_size": 16, "eval_episode_steps": 20, "episode_steps": 40, "log_every": 10}


@pytest.fixture
def store(tmp_path):
    return Store(f"sqlite:///{tmp_path}/runs.db")


def encoder_file(path, scale=1.0, shift=0.0):
    torch.manual_seed(0)
    encoder = ConvEncoder()
    with torch.no_grad():
        encoder.linear.weight.mul_(scale)
        encoder.linear.bias.mul_(scale).add_(shift)
    return str(save_encoder(path, encoder, method="atc", run_id=None))


def spec(tmp_path, encoder, **kw):
    return TransferSpec("dmc", encoder, task="run", seeds=(0,), distractors="none", overrides=TINY,
                        workspace=str(tmp_path), **kw)


def curve(store, run_id, key):
    return np.array(store.metric_series([run_id], key)[run_id][1])


def test_a_sample_stacks_frames_as_the_offline_data_does(tmp_path):
    files = [write_squares(tmp_path / f"{t}.h5", t, episodes=3, steps=12, seed=i) for i, t in enumerate(("walk", "stand"))]
    stacks = sample_stacks(files, frame_stack=3, count=20, seed=4)
    assert stacks.shape == (20, 9, 64, 64) and stacks.dtype == np.uint8
    assert np.array_equal(stacks, sample_stacks(files, 3, 20, seed=4))
    assert not np.array_equal(stacks, sample_stacks(files, 3, 20, seed=5))
    data = OfflineData.load(files, frame_stack=3)  # every stack of the files, the pretraining way
    every = {data.stack(torch.tensor([f]), torch.tensor([a]))[0].reshape(9, 64, 64).numpy().tobytes()
             for a, b in data.episode_frames for f in range(a, b + 1)}
    assert all(s.tobytes() in every for s in stacks)
    assert len(sample_stacks(files, 3, 10_000, seed=0)) == data.frames.shape[0]  # at most every frame once


def test_the_floor_is_a_share_of_the_median_std():
    features = torch.randn(500, 4) * torch.tensor([1.0, 2.0, 3.0, 0.0]) + 7.0
    stats = FeatureStatistics.of(features)
    median = features.double().std(0).median()
    assert torch.allclose(stats.mean, features.mean(0), atol=1e-5)
    assert stats.std[3] == pytest.approx(float(FLOOR * median), rel=1e-5)
    assert stats.std[2] == pytest.approx(float(features[:, 2].std()), rel=1e-5)
    with pytest.raises(ValueError, match="constant"):
        FeatureStatistics.of(torch.ones(10, 3))


def test_scaling_the_encoder_leaves_a_standardised_transfer_unchanged_and_a_raw_one_not(store, tmp_path,
                                                                                        one_thread):  # noqa: F811
    data = str(pretrain_squares(tmp_path))
    plain = encoder_file(tmp_path / "plain.pt")
    scaled = encoder_file(tmp_path / "scaled.pt", scale=4.0)  # a power of two: the same features, exactly x4
    runs = {}
    for name, path in (("plain", plain), ("scaled", scaled)):
        [std] = run(spec(tmp_path / name, path, features_data=(data,)), store)
        [raw] = run(spec(tmp_path / name, path, features="raw"), store)
        runs[name] = std.run_id, raw.run_id
    for key in ("eval/return", "sac/critic_loss", "sac/actor_loss"):
        assert len(curve(store, runs["plain"][0], key)) >= 3
        assert np.array_equal(curve(store, runs["plain"][0], key), curve(store, runs["scaled"][0], key)), key
    assert not np.allclose(curve(store, runs["plain"][1], "sac/critic_loss"),
                           curve(store, runs["scaled"][1], "sac/critic_loss"), rtol=0.1)
    recorded = store.get_run(runs["plain"][0]).config
    assert recorded["features"] == "standardised" and recorded["features.frames"] == 10_000
    assert store.get_run(runs["plain"][1]).config["features"] == "raw"
    from tarp_core.report.curves import collect_transfer_curves

    groups = collect_transfer_curves(store)  # both protocols: the raw runs say so
    assert {g.label: len(g.curves) for g in groups} == {"atc": 2, "atc (raw)": 2}
    assert {g.label for g in collect_transfer_curves(store, run_ids=[runs["plain"][1]])} == {"atc"}


def test_a_shifted_and_scaled_encoder_gives_the_same_standardised_features(tmp_path):
    from tarp_core.envs import get_suite
    from tarp_core.rl.representation import Representation
    from tarp_core.runs.transfer.features import features_config, standardise
    from tarp_core.encoders import load_encoder

    data = pretrain_squares(tmp_path)
    config = features_config(None, [str(data)], frozen=True)
    frames = torch.from_numpy(sample_stacks([str(p) for p in sorted(data.iterdir())], 3, 64, seed=1))
    features = []
    for name, scale, shift in (("plain", 1.0, 0.0), ("moved", 3.0, -2.5)):
        encoder = load_encoder(encoder_file(tmp_path / f"{name}.pt", scale, shift))[0]
        rep = standardise(Representation("frozen", "atc", encoder), config, None, get_suite("dmc"))
        with torch.no_grad():
            features.append(rep.encoder(frames))
    assert features[0].std(0).median() == pytest.approx(1.0, abs=0.3)
    assert torch.allclose(features[0], features[1], atol=1e-3)


def test_the_key_holds_the_protocol_and_raw_keeps_the_key_runs_had_before(store, tmp_path):
    data = str(pretrain_squares(tmp_path))
    path = encoder_file(tmp_path / "e.pt")
    raw, std = keys(spec(tmp_path, path, features="raw"), store), keys(spec(tmp_path, path, features_data=(data,)), store)
    assert raw != std
    from tarp_core.runs.spec import spec_key
    from tarp_core.runs.transfer import learner_config, recorded_config

    before = recorded_config(spec(tmp_path, path, features="raw"), learner_config(spec(tmp_path, path, features="raw")))
    before.pop("features")  # what a transfer recorded before the protocol existed
    assert raw[0] == spec_key("transfer", None, "dmc", "run", 0, before, [], store)
    other = tmp_path / "other"
    other.mkdir()
    write_squares(other / "stand-expert.h5", "stand", episodes=2, steps=6, seed=9)
    assert keys(spec(tmp_path, path, features_data=(str(other),)), store) != std  # other frames, another key


def test_bad_protocol_input_is_refused_in_one_line(store, tmp_path):
    from tarp_core.runs.transfer import check

    path = encoder_file(tmp_path / "e.pt")
    with pytest.raises(BadInput, match="--features-data PATH.*--features raw"):
        check(spec(tmp_path, path), store)  # a file with no pretraining data in the store
    with pytest.raises(BadInput, match="unknown --features 'whitened'"):
        check(spec(tmp_path, path, features="whitened"), store)
    target = write_squares(tmp_path / "run.h5", "run", episodes=1, steps=4)
    with pytest.raises(BadInput, match="target task"):
        check(spec(tmp_path, path, features_data=(target,)), store)
    (tmp_path / "junk.h5").write_bytes(b"not hdf5")
    with pytest.raises(BadInput, match="junk.h5"):
        check(spec(tmp_path, path, features_data=(str(tmp_path / "junk.h5"),)), store)
    with pytest.raises(BadInput, match="frozen encoders"):
        check(spec(tmp_path, "scratch", features="raw"), store)
    assert store.list_runs(kind="transfer") == []


def test_cli_refuses_a_bad_protocol_with_exit_2(tmp_path):
    result = run_tarp(tmp_path, "transfer", "--encoder", encoder_file(tmp_path / "e.pt"), "--features", "whitened",
                      timeout=120)
    assert result.returncode == 2 and "unknown --features 'whitened'" in result.stderr
    assert "Traceback" not in result.stderr


def test_a_standardised_transfer_resumes_to_the_rows_of_an_uninterrupted_one(store, tmp_path,
                                                                             one_thread):  # noqa: F811
    from tarp_core.runs.transfer import resume

    data = str(pretrain_squares(tmp_path))
    path = encoder_file(tmp_path / "e.pt")
    overrides = dict(TINY, checkpoint_every=120)
    whole_spec = TransferSpec("dmc", path, task="run", seeds=(0,), distractors="none", overrides=overrides,
                              workspace=str(tmp_path / "whole"), features_data=(data,))
    [whole] = run(whole_spec, Store(f"sqlite:///{tmp_path}/whole.db"))

    def stop_after_the_checkpoint(label, done, total, **_):
        if done >= 160:
            raise KeyboardInterrupt

    interrupted = TransferSpec("dmc", path, task="run", seeds=(0,), distractors="none", overrides=overrides,
                               workspace=str(tmp_path / "cut"), features_data=(data,))
    with pytest.raises(KeyboardInterrupt):
        run(interrupted, store, stop_after_the_checkpoint)
    [cut] = store.list_runs(kind="transfer")
    assert cut.status == "interrupted" and list((tmp_path / "cut" / "checkpoints").glob("*/resume.pt"))
    resume([cut.id], store, str(tmp_path / "cut"))
    reference = Store(f"sqlite:///{tmp_path}/whole.db")
    rows = lambda s, i: sorted((m.step, m.key, m.value) for m in s.metrics(i))  # noqa: E731
    assert store.get_run(cut.id).status == "completed"
    assert rows(store, cut.id) == rows(reference, whole.run_id)
