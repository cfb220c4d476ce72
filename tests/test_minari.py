"""Minari datasets both ways, with the real minari package: tarp -> Minari -> tarp is lossless, minari loads what
tarp writes, and tarp imports what Minari's own DataCollector records (refusing data without fitting images)."""

import json
import warnings

import gymnasium as gym
import h5py
import numpy as np
import pytest

from helpers import run_tarp
from tarp_core.data.hdf5 import DatasetWriter, Episode, open_dataset
from tarp_core.data.minari_io import default_dataset_id, export_minari
from tarp_core.runs.minari_import import import_minari
from tarp_core.data.offline import OfflineData
from tarp_core.envs import make
from tarp_core.errors import BadInput

minari = pytest.importorskip("minari", reason="minari is not installed (pip install 'tarp[minari]')")


def write_file(path, suite="dmc", task="walk", channels=3, size=32, discrete=False, rewards=True, success=True,
               episodes=3, seed=0):
    """A tarp file of random episodes (every array kind the format has); returns its path."""
    rng = np.random.default_rng(seed)
    action_space = ({"type": "discrete", "n": 5} if discrete else
                    {"type": "box", "shape": [3], "low": [-1.0, -2.0, -1.0], "high": [1.0, 2.0, 0.5]})
    attrs = {"suite": suite, "task": task, "policy": "noisy:0.3", "seed": seed, "image_shape": (size, size, channels),
             "action_space": action_space, "distractors": "images",
             "supervision": "rewards" if rewards else "demonstrations", "frame_stack": 3, "action_repeat": 2,
             "max_steps": None, "note": {"nested": [1, 2.5, "x"]}}
    with DatasetWriter(path, attrs) as writer:
        for e in range(episodes):
            steps = 5 + 3 * e
            writer.add_episode(Episode(
                observations=rng.integers(0, 256, (steps + 1, size, size, channels), dtype=np.uint8),
                actions=(rng.integers(0, 5, steps).astype(np.int64) if discrete
                         else rng.uniform(-1, 1, (steps, 3)).astype(np.float32)),
                rewards=rng.normal(size=steps).astype(np.float32) if rewards else None,
                terminations=np.eye(1, steps, steps - 1, dtype=bool)[0] if e == 0 else np.zeros(steps, bool),
                truncations=np.zeros(steps, bool) if e == 0 else np.eye(1, steps, steps - 1, dtype=bool)[0],
                states=rng.normal(size=(steps + 1, 7)).astype(np.float32),
                background_ids=np.full(steps + 1, e + 4, np.int32),
                seed=1000 + e,
                successes=(rng.integers(0, 2, steps + 1).astype(np.float32) if success else None)))
    return path


def h5_contents(path):
    """Every dataset (dtype, shape, bytes) and every attribute of an HDF5 file, by name."""
    out = {}
    with h5py.File(path) as f:
        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                value = obj[()]
                out[name] = (value.dtype.str, value.shape, value.tobytes())
            for key, value in obj.attrs.items():
                out[f"{name}@{key}"] = value.tolist() if isinstance(value, np.ndarray) else value
        visit("", f)
        f.visititems(visit)
    return out


@pytest.mark.parametrize("kind", ["rewards-box-success", "demonstrations-discrete-grey"])
def test_round_trip_is_lossless_and_minari_loads_the_export(tmp_path, monkeypatch, kind):
    if kind.startswith("rewards"):
        original = write_file(tmp_path / "walk.h5")
    else:
        original = write_file(tmp_path / "frags.h5", suite="doom", task="frags", channels=1, size=64, discrete=True,
                              rewards=False, success=False)
    root = tmp_path / "minari"
    result = export_minari(original, root)
    with open_dataset(original) as ds:
        assert result["dataset_id"] == default_dataset_id(ds.attrs)
        expected = list(ds.episodes())
        attrs = dict(ds.attrs)

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    dataset = minari.load_dataset(result["dataset_id"])  # the real package, its own reader
    assert dataset.total_episodes == len(expected) and dataset.total_steps == sum(e.num_steps for e in expected)
    assert dataset.observation_space == gym.spaces.Box(0, 255, attrs["image_shape"], np.uint8)
    if attrs["action_space"]["type"] == "discrete":
        assert dataset.action_space == gym.spaces.Discrete(5)
    else:
        assert dataset.action_space == gym.spaces.Box(np.array([-1, -2, -1], np.float32),
                                                      np.array([1, 2, 0.5], np.float32), (3,), np.float32)
    meta = dataset.storage.metadata
    assert meta["tarp"]["note"] == {"nested": [1, 2.5, "x"]} and meta["tarp"]["suite"] == attrs["suite"]
    assert not meta["jpeg_encoding"]
    seeds = [m["seed"] for m in dataset.storage.get_episode_metadata(dataset.episode_indices)]
    assert seeds == [e.seed for e in expected]
    for ep, mine in zip(dataset.iterate_episodes(), expected):
        assert ep.observations.dtype == np.uint8 and np.array_equal(ep.observations, mine.observations)
        assert ep.actions.dtype == mine.actions.dtype and np.array_equal(ep.actions, mine.actions)
        assert np.array_equal(ep.rewards, mine.rewards if mine.rewards is not None else np.zeros(mine.num_steps))
        assert np.array_equal(ep.terminations, mine.terminations) and np.array_equal(ep.truncations, mine.truncations)
        assert np.array_equal(ep.infos["state"], mine.states)
        assert np.array_equal(ep.infos["background_id"], mine.background_ids)
        assert ("success" in ep.infos) == (mine.successes is not None)
        if mine.successes is not None:
            assert np.array_equal(ep.infos["success"], mine.successes)

    back = import_minari(result["dataset_id"], out_path=tmp_path / "back.h5")
    assert back.suite == attrs["suite"] and back.episodes == len(expected)
    assert h5_contents(back.path) == h5_contents(original)  # every array byte for byte, every attribute


def test_cli_export_and_import_with_store_record(tmp_path, monkeypatch):
    first, second = write_file(tmp_path / "walk.h5"), write_file(tmp_path / "stand.h5", task="stand", seed=1)
    root = tmp_path / "minari root"
    done = run_tarp(tmp_path, "datasets", "export", str(first), "--minari", str(root), "--id", "lab/walker/walk-v3")
    assert done.returncode == 0, done.stderr
    assert (root / "lab/walker/walk-v3/data/metadata.json").is_file()
    assert (root / "lab/walker/walk-v3/data/main_data.hdf5").is_file()
    again = run_tarp(tmp_path, "datasets", "export", str(first), "--minari", str(root), "--id", "lab/walker/walk-v3")
    assert again.returncode == 2 and "exists already" in again.stderr and "Traceback" not in again.stderr
    both = run_tarp(tmp_path, "datasets", "export", str(first), str(second), "--minari", str(root), "--id", "a/b-v0")
    assert both.returncode == 2 and "one Minari dataset" in both.stderr
    bad_id = run_tarp(tmp_path, "datasets", "export", str(first), "--minari", str(root), "--id", "no version")
    assert bad_id.returncode == 2 and "NAMESPACE/NAME-vN" in bad_id.stderr
    done = run_tarp(tmp_path, "datasets", "export", str(first), str(second), "--minari", str(root), "--json")
    assert done.returncode == 0, done.stderr
    assert [r["dataset_id"] for r in json.loads(done.stdout)] == ["tarp/dmc/walk-noisy0_3-v0",
                                                                    "tarp/dmc/stand-noisy0_3-v0"]

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    done = run_tarp(tmp_path, "datasets", "import", "lab/walker/walk-v3", "--json")
    assert done.returncode == 0, done.stderr
    imported = json.loads(done.stdout)
    assert imported["path"] == "datasets/dmc/walk-noisy0.3.h5" and imported["registered_id"] >= 1
    assert h5_contents(tmp_path / imported["path"]) == h5_contents(first)
    listed = run_tarp(tmp_path, "datasets", "list", "--json")
    assert [r["task"] for r in json.loads(listed.stdout)] == ["walk"]
    exists = run_tarp(tmp_path, "datasets", "import", "lab/walker/walk-v3")
    assert exists.returncode == 2 and "--force" in exists.stderr
    by_folder = run_tarp(tmp_path, "datasets", "import", str(root / "lab/walker/walk-v3"), "--out",
                         str(tmp_path / "copy.h5"))
    assert by_folder.returncode == 0, by_folder.stderr
    missing = run_tarp(tmp_path, "datasets", "import", "lab/walker/run-v0")
    assert missing.returncode == 2 and "no Minari dataset lab/walker/run-v0" in missing.stderr
    wrong_size = run_tarp(tmp_path, "datasets", "import", "lab/walker/walk-v3", "--set", "env.image_size=64",
                          "--out", str(tmp_path / "x.h5"))
    assert wrong_size.returncode == 2 and "do not fit" in wrong_size.stderr and not (tmp_path / "x.h5").exists()


def _collect_with_datacollector(env, dataset_id, root, monkeypatch, episodes=2, steps=12, record_infos=True):
    """Record `env` with Minari's own DataCollector (random actions) and create the dataset `dataset_id`."""
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    collector = minari.DataCollector(env, record_infos=record_infos)
    collector.action_space.seed(0)
    for episode in range(episodes):
        collector.reset(seed=episode)
        for _ in range(steps):
            _, _, terminated, truncated, _ = collector.step(collector.action_space.sample())
            if terminated or truncated:
                break
    with warnings.catch_warnings():  # minari's advice to name an evaluation env
        warnings.simplefilter("ignore", UserWarning)
        dataset = collector.create_dataset(dataset_id, algorithm_name="random", author="test", description="test",
                                           code_permalink="-", author_email="-")
    collector.close()
    return dataset


def test_import_of_a_datacollector_recording_feeds_pretraining(tmp_path, monkeypatch):
    root = tmp_path / "minari"
    env = make("gym:CartPole-v1", "CartPole-v1", seed=0)  # tarp's env: (9, 64, 64) stacks, info state/background
    dataset = _collect_with_datacollector(env, "cartpole/pixels-v0", root, monkeypatch)
    recorded = list(dataset.iterate_episodes())
    done = run_tarp(tmp_path, "datasets", "import", "cartpole/pixels-v0", "--suite", "gym:CartPole-v1", "--json")
    assert done.returncode == 0, done.stderr
    path = tmp_path / json.loads(done.stdout)["path"]
    with open_dataset(path) as ds:
        assert ds.attrs["suite"] == "gym:CartPole-v1" and ds.attrs["policy"] == "minari:cartpole/pixels-v0"
        assert ds.num_episodes == len(recorded) and ds.image_shape == (64, 64, 3)
        for mine, theirs in zip(ds.episodes(), recorded):
            assert np.array_equal(mine.observations, theirs.observations[:, -3:].transpose(0, 2, 3, 1))
            assert np.array_equal(mine.actions, theirs.actions) and mine.actions.dtype == np.int64
            assert np.array_equal(mine.rewards, theirs.rewards.astype(np.float32))
            assert np.array_equal(mine.states, theirs.infos["state"]) and (mine.background_ids == -1).all()
    data = OfflineData.load([str(path)], frame_stack=3)  # the pretraining reader: stacks rebuilt by index
    assert data.info.suite == "gym:CartPole-v1" and data.info.image_size == 64
    done = run_tarp(tmp_path, "pretrain", "--env", "gym:CartPole-v1", "--method", "tarp-bc", "--data", str(path),
                    "--steps", "2", "--set", "batch_size=4", "--allow-target-data", "--json")
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["steps"] == 2


def test_import_refuses_datasets_without_fitting_images(tmp_path, monkeypatch):
    from gymnasium.wrappers import AddRenderObservation

    root = tmp_path / "minari"
    _collect_with_datacollector(gym.make("CartPole-v1"), "cartpole/vector-v0", root, monkeypatch, steps=4,
                                record_infos=False)
    with pytest.raises(BadInput, match="has no image observations"):
        import_minari("cartpole/vector-v0", out_dir=tmp_path / "datasets")
    big = AddRenderObservation(gym.make("CartPole-v1", render_mode="rgb_array"), render_only=True)
    _collect_with_datacollector(big, "cartpole/render-v0", root, monkeypatch, episodes=1, steps=3,
                                record_infos=False)
    done = run_tarp(tmp_path, "datasets", "import", "cartpole/render-v0")  # suite gym:CartPole-v1 from its env spec
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert "frames of shape (400, 600, 3), which do not fit" in done.stderr
    assert not list(tmp_path.glob("datasets/**/*.h5*"))  # nothing written, not even a partial file
    stacked = make("gym:CartPole-v1", "CartPole-v1", seed=0, frame_stack=2)
    _collect_with_datacollector(stacked, "cartpole/stack2-v0", root, monkeypatch, episodes=1, steps=3)
    with pytest.raises(BadInput, match=r"\(6, 64, 64\), which do not fit"):
        import_minari("cartpole/stack2-v0", out_dir=tmp_path / "datasets", suite="gym:CartPole-v1")
    with pytest.raises(BadInput, match="not written by tarp and names no gymnasium env"):
        import_minari("cartpole/stack2-v0", out_dir=tmp_path / "datasets")
    ok = import_minari("cartpole/stack2-v0", out_dir=tmp_path / "datasets", suite="gym:CartPole-v1",
                       env_options={"frame_stack": 2})
    assert ok.episodes == 1
