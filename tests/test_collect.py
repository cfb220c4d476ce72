"""Data collection on the real distracting walker: tiny episodes, real files, real SQLite store."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from tarp_core.data.datasets import dataset_path, episode_seed
from tarp_core.data.hdf5 import dataset_checksum, open_dataset
from tarp_core.envs import make
from tarp_core.errors import BadInput
from tarp_core.runs.collect import collect, plan_collection

STEPS = 6  # agent steps per episode (max_steps), so each collection takes a fraction of a second


def episodes_of(path):
    with open_dataset(path) as ds:
        return list(ds.episodes())


def assert_same_episodes(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert x.seed == y.seed
        for name in ("observations", "actions", "rewards", "terminations", "truncations", "states",
                     "background_ids"):
            np.testing.assert_array_equal(getattr(x, name), getattr(y, name), err_msg=name)


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    """Three random-policy walk episodes collected by one process."""
    out = tmp_path_factory.mktemp("serial")
    return collect("dmc", "walk", "random", 3, out_dir=out, seed=4, max_steps=STEPS)


def test_collected_file_holds_single_frames_of_the_env(serial):
    assert serial.name == "walk-random.h5" and serial.parent.name == "dmc"
    with open_dataset(serial) as ds:
        assert (ds.num_episodes, ds.num_steps) == (3, 3 * STEPS)
        assert ds.attrs["image_shape"] == (64, 64, 3) and ds.attrs["frame_stack"] == 3
        assert ds.attrs["action_space"]["type"] == "box" and ds.attrs["max_steps"] == STEPS
        ep = ds.episode(0)
    assert ep.observations.shape == (STEPS + 1, 64, 64, 3) and ep.observations.dtype == np.uint8
    assert ep.actions.shape == (STEPS, 6) and ep.states.shape == (STEPS + 1, 24)
    assert ep.truncations.tolist() == [False] * (STEPS - 1) + [True]
    assert ep.seed == episode_seed(4, 0)
    # Frame 0 is the newest frame of the env's first stacked observation, as (H, W, C).
    env = make("dmc", "walk", seed=4)
    obs, info = env.reset(seed=ep.seed)
    env.close()
    np.testing.assert_array_equal(ep.observations[0], obs[-3:].transpose(1, 2, 0))
    np.testing.assert_array_equal(ep.states[0], info["state"])
    assert ep.background_ids[0] == info["background_id"]


def test_two_workers_collect_the_same_episodes(serial, tmp_path):
    parallel = collect("dmc", "walk", "random", 3, out_dir=tmp_path, seed=4, workers=2, max_steps=STEPS)
    assert_same_episodes(episodes_of(serial), episodes_of(parallel))


class Crash(Exception):
    pass


def test_interrupted_collection_resumes_to_the_same_file(serial, tmp_path):
    def crash_after_first(phase, done, total, **fields):
        if done == 1:
            raise Crash()

    with pytest.raises(Crash):
        collect("dmc", "walk", "random", 3, out_dir=tmp_path, seed=4, max_steps=STEPS,
                progress=crash_after_first)
    final = dataset_path(tmp_path, "dmc", "walk", "random")
    partial = final.with_name(final.name + ".partial")
    assert partial.exists() and not final.exists()
    with open_dataset(partial) as ds:
        assert ds.num_episodes == 1
    with pytest.raises(BadInput, match="pass --resume to continue it"):
        collect("dmc", "walk", "random", 3, out_dir=tmp_path, seed=4, max_steps=STEPS)

    with pytest.raises(BadInput, match="cannot resume: it was collected with max_steps=6, not 7"):
        plan_collection("dmc", "walk", "random", 3, out_dir=tmp_path, seed=4, max_steps=STEPS + 1, resume=True)

    resumed = collect("dmc", "walk", "random", 3, out_dir=tmp_path, seed=4, max_steps=STEPS, resume=True)
    assert resumed == final and not partial.exists()
    assert_same_episodes(episodes_of(serial), episodes_of(resumed))
    with pytest.raises(BadInput, match="already exists; pass --resume to keep it or --force"):
        collect("dmc", "walk", "random", 3, out_dir=tmp_path, seed=4, max_steps=STEPS)


def test_demonstrations_store_no_rewards_and_the_store_records_the_run(tmp_path):
    from tarp_core.store import Store

    store = Store(f"sqlite:///{tmp_path / 'runs.db'}")
    path = collect("dmc", "stand", "random", 2, out_dir=tmp_path, seed=1, max_steps=STEPS,
                   supervision="demonstrations", store=store)
    with open_dataset(path) as ds:
        assert not ds.has_rewards and ds.attrs["supervision"] == "demonstrations"
        assert all(ep.rewards is None for ep in ds.episodes())
    [record] = store.list_datasets(suite="dmc")
    assert (record.task, record.policy, record.episodes, record.steps) == ("stand", "random", 2, 2 * STEPS)
    assert record.checksum == dataset_checksum(path) and record.size_bytes == path.stat().st_size
    assert record.supervision == "demonstrations"
    run = store.get_run(record.collect_run_id)
    assert (run.kind, run.method, run.task, run.status, run.seed) == ("collect", "random", "stand", "completed", 1)
    returns = store.metrics(run.id, key="episode/return")
    assert [m.step for m in returns] == [0, 1]


def test_bad_names_are_refused_before_anything_is_written(tmp_path):
    with pytest.raises(BadInput, match="unknown env 'dmx'"):
        plan_collection("dmx", "walk", "random", 2, out_dir=tmp_path)
    with pytest.raises(BadInput, match="'jump'"):
        plan_collection("dmc", "jump", "random", 2, out_dir=tmp_path)
    with pytest.raises(BadInput, match="unknown policy 'greedy'"):
        plan_collection("dmc", "walk", "greedy", 2, out_dir=tmp_path)
    assert list(tmp_path.iterdir()) == []


def tarp(*args, cwd):
    env = dict(os.environ, TARP_DB=f"sqlite:///{cwd / 'runs.db'}")
    return subprocess.run([sys.executable, "-m", "tarp_cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=120)


def test_cli_collect_list_and_verify(tmp_path):
    done = tarp("collect", "--tasks", "walk", "--policy", "random", "--episodes", "2",
                "--max-steps", str(STEPS), "--json", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    [summary] = json.loads(done.stdout)
    assert summary["path"] == "datasets/dmc/walk-random.h5" and summary["steps"] == 2 * STEPS
    again = tarp("collect", "--tasks", "walk", "--policy", "random", "--episodes", "2", cwd=tmp_path)
    assert again.returncode == 2 and "pass --resume to keep it or --force" in again.stderr
    bad = tarp("collect", "--tasks", "walk,jump", "--policy", "random", cwd=tmp_path)
    assert bad.returncode == 2 and "'jump'" in bad.stderr

    listed = tarp("datasets", "list", "--json", cwd=tmp_path)
    assert [d["task"] for d in json.loads(listed.stdout)] == ["walk"]
    (tmp_path / "junk.h5").write_text("junk")
    verified = tarp("datasets", "verify", "datasets/dmc/walk-random.h5", "junk.h5", cwd=tmp_path)
    assert verified.returncode == 2
    assert "OK datasets/dmc/walk-random.h5" in verified.stdout and "matches the store's record" in verified.stdout
    assert "junk.h5: not an HDF5 file" in verified.stdout
