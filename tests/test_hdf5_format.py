"""The dataset file format: round trip, validation messages, atomic writes and resumption."""

import hashlib
import os
import signal
import subprocess
import sys
import textwrap

import h5py
import numpy as np
import pytest

from tarp_core.data.hdf5 import DatasetWriter, Episode, dataset_checksum, open_dataset
from tarp_core.errors import BadInput

H, W, C, A, S = 8, 6, 3, 2, 5


def make_attrs(**overrides):
    attrs = {"suite": "dmc", "task": "walk", "policy": "random", "seed": 3, "image_shape": (H, W, C),
             "action_space": {"type": "box", "shape": [A], "low": [-1.0] * A, "high": [1.0] * A},
             "distractors": "images", "supervision": "rewards"}
    attrs.update(overrides)
    return attrs


def make_episode(rng, steps, rewards=True, discrete=False, seed=None):
    return Episode(
        observations=rng.integers(0, 256, (steps + 1, H, W, C), dtype=np.uint8),
        actions=(rng.integers(0, 4, steps).astype(np.int64) if discrete
                 else rng.uniform(-1, 1, (steps, A)).astype(np.float32)),
        rewards=rng.normal(size=steps).astype(np.float32) if rewards else None,
        terminations=np.zeros(steps, bool),
        truncations=np.arange(steps) == steps - 1,
        states=rng.normal(size=(steps + 1, S)).astype(np.float32),
        background_ids=rng.integers(0, 9, steps + 1).astype(np.int32),
        seed=seed,
    )


def write(path, episodes, **attrs):
    with DatasetWriter(path, make_attrs(**attrs)) as writer:
        for ep in episodes:
            writer.add_episode(ep)
    return path


def assert_same_episode(a: Episode, b: Episode):
    for name in ("observations", "actions", "rewards", "terminations", "truncations", "states", "background_ids"):
        x, y = getattr(a, name), getattr(b, name)
        if x is None or y is None:
            assert x is None and y is None, name
            continue
        assert x.dtype == y.dtype and x.shape == y.shape, name
        np.testing.assert_array_equal(x, y, err_msg=name)


def test_round_trip_keeps_values_dtypes_and_attributes(tmp_path):
    rng = np.random.default_rng(0)
    episodes = [make_episode(rng, 7, seed=11), make_episode(rng, 4, seed=12)]
    path = write(tmp_path / "walk.h5", episodes)
    assert not (tmp_path / "walk.h5.partial").exists()
    with open_dataset(path) as ds:
        assert (ds.num_episodes, ds.num_steps, ds.has_rewards) == (2, 11, True)
        assert ds.episode_lengths == [7, 4] and ds.state_dim == S
        a = ds.attrs
        assert (a["suite"], a["task"], a["policy"], a["seed"]) == ("dmc", "walk", "random", 3)
        assert a["image_shape"] == (H, W, C) and a["action_space"]["shape"] == [A]
        assert (a["supervision"], a["distractors"], a["format_version"]) == ("rewards", "images", 1)
        assert (a["total_episodes"], a["total_steps"]) == (2, 11) and a["tarp_version"]
        for original, stored in zip(episodes, ds.episodes()):
            assert_same_episode(original, stored)
        assert [ds.episode(i).seed for i in range(2)] == [11, 12]
        assert ds.episode_returns() == pytest.approx([float(e.rewards.sum()) for e in episodes])
    with h5py.File(path) as f:  # the layout itself: Minari's episode groups, one frame per chunk
        obs = f["episode_00000/observations"]
        assert obs.chunks == (1, H, W, C) and obs.compression == "lzf"
        assert f["episode_00001/infos/background_id"].dtype == np.int32
    assert dataset_checksum(path) == hashlib.sha256(path.read_bytes()).hexdigest()


def test_discrete_actions_and_demonstrations_without_rewards(tmp_path):
    rng = np.random.default_rng(1)
    episodes = [make_episode(rng, 5, rewards=False, discrete=True)]
    path = write(tmp_path / "d.h5", episodes, supervision="demonstrations",
                 action_space={"type": "discrete", "n": 4})
    with open_dataset(path) as ds:
        assert not ds.has_rewards and ds.episode_returns() is None
        ep = ds.episode(0)
        assert ep.rewards is None and ep.actions.dtype == np.int64
        assert_same_episode(episodes[0], ep)
    with h5py.File(path) as f:
        assert "rewards" not in f["episode_00000"]


def test_writer_rejects_episodes_that_do_not_fit(tmp_path):
    rng = np.random.default_rng(2)
    with DatasetWriter(tmp_path / "x.h5", make_attrs()) as writer:
        bad = make_episode(rng, 3)
        bad.observations = bad.observations.astype(np.float32)
        with pytest.raises(ValueError, match=r"observations has dtype float32 \(expected uint8\)"):
            writer.add_episode(bad)
        short = make_episode(rng, 3)
        short.actions = short.actions[:2]
        with pytest.raises(ValueError, match="actions has 2 rows but observations has 4 frames"):
            writer.add_episode(short)
        with pytest.raises(ValueError, match="rewards"):
            writer.add_episode(make_episode(rng, 3, rewards=False))
        writer.add_episode(make_episode(rng, 3))


@pytest.fixture
def good_file(tmp_path):
    rng = np.random.default_rng(3)
    return write(tmp_path / "walk.h5", [make_episode(rng, 4) for _ in range(4)])


def test_missing_and_non_hdf5_files_are_named(tmp_path):
    with pytest.raises(BadInput, match=r"^no such dataset file: .*x\.h5$"):
        open_dataset(tmp_path / "x.h5")
    text = tmp_path / "notes.h5"
    text.write_text("not data")
    with pytest.raises(BadInput, match=r"notes\.h5: not an HDF5 file$"):
        open_dataset(text)


def test_missing_attribute_is_named(good_file):
    with h5py.File(good_file, "r+") as f:
        del f.attrs["suite"]
    with pytest.raises(BadInput, match=r"walk\.h5: missing file attribute 'suite'$"):
        open_dataset(good_file)


def test_mismatched_lengths_are_named(good_file):
    with h5py.File(good_file, "r+") as f:
        g = f["episode_00003"]
        actions = g["actions"][()]
        del g["actions"]
        g["actions"] = actions[:3]
    with pytest.raises(BadInput) as err:
        open_dataset(good_file)
    assert str(err.value) == (f"{good_file}: episode_00003/actions has 3 rows but observations has 5 frames "
                              f"(expected 4)")


def test_float_observations_are_named(good_file):
    with h5py.File(good_file, "r+") as f:
        g = f["episode_00001"]
        obs = g["observations"][()]
        del g["observations"]
        g["observations"] = obs.astype(np.float32) / 255
    with pytest.raises(BadInput, match=r"episode_00001/observations has dtype float32 \(expected uint8\)$"):
        open_dataset(good_file)


def test_counts_must_match_the_episodes(good_file):
    with h5py.File(good_file, "r+") as f:
        f.attrs["total_steps"] = 99
    with pytest.raises(BadInput, match="total_steps is 99 but the episodes hold 16 steps"):
        open_dataset(good_file)


CRASHING_WRITER = textwrap.dedent("""
    import sys, time
    import numpy as np
    sys.path.insert(0, {tests!r})
    from test_hdf5_format import make_attrs, make_episode
    from tarp_core.data.hdf5 import DatasetWriter
    rng = np.random.default_rng(5)
    writer = DatasetWriter({path!r}, make_attrs())
    for i in range(100):
        writer.add_episode(make_episode(rng, 6, seed=i))
        print(i + 1, flush=True)
        time.sleep(0.2 if i < 1 else 30)  # killed while "collecting" the third episode
""")


def test_a_killed_writer_leaves_a_partial_file_that_resume_completes(tmp_path):
    path = tmp_path / "walk.h5"
    partial = tmp_path / "walk.h5.partial"
    script = CRASHING_WRITER.format(tests=os.path.dirname(__file__), path=str(path))
    child = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "1"
        assert child.stdout.readline().strip() == "2"
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=10)
    assert not path.exists() and partial.exists()
    with pytest.raises(BadInput, match="interrupted collection left .*walk.h5.partial"):
        open_dataset(path)
    with open_dataset(partial) as ds:  # the partial file is a valid dataset of its finished episodes
        assert ds.num_episodes == 2

    # An unfinished trailing group (written but not counted) is dropped on resume.
    with h5py.File(partial, "r+") as f:
        f.create_group("episode_00002").create_dataset("observations", data=np.zeros((3, H, W, C), np.uint8))
    rng = np.random.default_rng(6)
    with DatasetWriter(path, make_attrs(), resume=True) as writer:
        assert (writer.num_episodes, writer.num_steps) == (2, 12)
        writer.add_episode(make_episode(rng, 2, seed=2))
    assert path.exists() and not partial.exists()
    with open_dataset(path) as ds:
        assert ds.episode_lengths == [6, 6, 2]
        assert [ep.seed for ep in ds.episodes()] == [0, 1, 2]


def test_resume_refuses_a_partial_file_of_another_collection(tmp_path):
    rng = np.random.default_rng(7)
    writer = DatasetWriter(tmp_path / "walk.h5", make_attrs())
    writer.add_episode(make_episode(rng, 3))
    writer.abort()
    with pytest.raises(BadInput, match="cannot resume: it was collected with policy='random', not 'expert'"):
        DatasetWriter(tmp_path / "walk.h5", make_attrs(policy="expert"), resume=True)
