"""Meta-World data end to end: success flags in the HDF5 format, `tarp collect` with workers, and a
tiny collect -> pretrain -> transfer chain."""

import json
import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from tarp_cli.collect_cmd import resolve_tasks
from tarp_core.data.hdf5 import DatasetWriter, Episode, open_dataset
from tarp_core.envs import get_suite
from tarp_core.errors import BadInput

REPO = Path(__file__).resolve().parents[1]
ATTRS = {"suite": "metaworld", "task": "push", "policy": "expert", "seed": 0, "image_shape": (8, 8, 3),
         "action_space": {"type": "box", "shape": [4], "low": [-1] * 4, "high": [1] * 4},
         "distractors": "images", "supervision": "rewards"}


def tarp(cwd, *args, timeout=1200):
    """The real entry point in a fresh process, so that exit codes are the ones users see."""
    env = dict(os.environ, MUJOCO_GL="egl", TARP_DB=f"sqlite:///{cwd / 'runs.db'}")
    env["PYTHONPATH"] = str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")
    return subprocess.run([sys.executable, "-m", "tarp_cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=timeout)


def episode(steps=5, success=None, seed=0):
    rng = np.random.default_rng(seed)
    return Episode(observations=rng.integers(0, 255, (steps + 1, 8, 8, 3), dtype=np.uint8),
                   actions=rng.uniform(-1, 1, (steps, 4)).astype(np.float32),
                   rewards=rng.uniform(0, 1, steps).astype(np.float32),
                   terminations=np.zeros(steps, bool), truncations=np.eye(1, steps, steps - 1, dtype=bool)[0],
                   states=rng.normal(size=(steps + 1, 39)).astype(np.float32),
                   background_ids=np.full(steps + 1, 3, np.int32), seed=seed, successes=success)


# -- the format ---------------------------------------------------------------------------------

def test_success_flags_round_trip(tmp_path):
    flags = [np.array([0, 0, 1, 1, 0, 0], np.float32), np.zeros(6, np.float32)]
    with DatasetWriter(tmp_path / "s.h5", ATTRS) as writer:
        for i, f in enumerate(flags):
            writer.add_episode(episode(success=f, seed=i))
    with open_dataset(tmp_path / "s.h5") as ds:
        assert ds.has_success and ds.episode_successes() == [True, False]
        for i, f in enumerate(flags):
            got = ds.episode(i).successes
            assert got.dtype == np.float32 and np.array_equal(got, f)


def test_a_file_without_success_stays_valid(tmp_path):
    with DatasetWriter(tmp_path / "plain.h5", ATTRS) as writer:
        writer.add_episode(episode())
    with open_dataset(tmp_path / "plain.h5") as ds:
        assert not ds.has_success and ds.episode_successes() is None
        ep = ds.episode(0)
        assert ep.successes is None and ep.succeeded is None


def test_uint8_flags_are_read_and_bad_flags_are_named(tmp_path):
    path = tmp_path / "u8.h5"
    with DatasetWriter(path, ATTRS) as writer:
        writer.add_episode(episode(success=np.array([0, 1, 0, 0, 0, 0], np.uint8)))
    with open_dataset(path) as ds:
        assert ds.episode(0).successes.dtype == np.float32 and ds.episode_successes() == [True]
    with DatasetWriter(tmp_path / "w.h5", ATTRS) as writer:
        with pytest.raises(ValueError, match=r"infos/success has shape \(5,\) \(expected \(6,\)"):
            writer.add_episode(episode(success=np.zeros(5, np.float32)))
        with pytest.raises(ValueError, match="infos/success has dtype bool"):
            writer.add_episode(episode(success=np.zeros(6, bool)))
        writer.add_episode(episode(success=np.zeros(6, np.float32)))
        with pytest.raises(ValueError, match="missing infos/success, which earlier episodes have"):
            writer.add_episode(episode())
    # A file edited so that one episode lost its flags is refused with the episode's name.
    with DatasetWriter(tmp_path / "mixed.h5", ATTRS) as writer:
        writer.add_episode(episode(success=np.zeros(6, np.float32)))
        writer.add_episode(episode(success=np.zeros(6, np.float32), seed=1))
    with h5py.File(tmp_path / "mixed.h5", "r+") as f:
        del f["episode_00001/infos/success"]
    with pytest.raises(BadInput, match="episode_00001: missing infos/success"):
        open_dataset(tmp_path / "mixed.h5")


# -- task sets ------------------------------------------------------------------------------------

def test_pretrain_and_target_words_select_the_task_sets():
    suite = get_suite("metaworld")
    assert resolve_tasks(suite, "pretrain") == list(suite.pretrain_tasks)
    assert resolve_tasks(suite, "target") == list(suite.target_tasks)
    both = resolve_tasks(suite, "target,push,pretrain")
    assert both[:7] == list(suite.target_tasks) + ["push"] and len(both) == 21  # no task twice
    with pytest.raises(BadInput, match="'push-v3'.*button-press-wall"):
        resolve_tasks(suite, "push-v3")


# -- the CLI --------------------------------------------------------------------------------------

def test_collect_two_tasks_with_two_workers_records_success(tmp_path):
    done = tarp(tmp_path, "collect", "--env", "metaworld", "--tasks", "door-lock,button-press-wall",
                "--episodes", "2", "--max-steps", "6", "--workers", "2", "--json")
    assert done.returncode == 0, done.stderr
    results = json.loads(done.stdout)
    assert [r["task"] for r in results] == ["door-lock", "button-press-wall"]
    for r in results:
        assert r["episodes"] == 2 and r["steps"] == 12 and r["success_rate"] == 0.0  # 6 steps: too short
        with open_dataset(tmp_path / r["path"]) as ds:
            assert ds.attrs["suite"] == "metaworld" and ds.attrs["image_shape"] == (64, 64, 3)
            assert ds.attrs["action_repeat"] == 2 and ds.attrs["frame_stack"] == 3
            ep = ds.episode(1)
            assert ep.observations.shape == (7, 64, 64, 3) and ep.states.shape == (7, 39)
            assert ep.actions.shape == (6, 4) and np.all(np.abs(ep.actions) <= 1)
            assert ep.successes.shape == (7,) and ep.truncations.tolist() == [False] * 5 + [True]


@pytest.mark.slow
def test_collect_pretrain_transfer_chain(tmp_path):
    """Expert data of two tasks -> tarp-bc encoder -> SAC on a target task with it, all through the CLI."""
    done = tarp(tmp_path, "collect", "--env", "metaworld", "--tasks", "door-lock,button-press",
                "--episodes", "2", "--max-steps", "40", "--json")
    assert done.returncode == 0, done.stderr
    files = [r["path"] for r in json.loads(done.stdout)]
    done = tarp(tmp_path, "pretrain", "--method", "tarp-bc", "--env", "metaworld", *sum((["--data", f] for f in files), []),
                "--steps", "6", "--set", "batch_size=8", "--set", "log_every=2", "--set", "checkpoint_every=6",
                "--set", "threads=1", "--json")
    assert done.returncode == 0, done.stderr
    pretrained = json.loads(done.stdout)
    assert pretrained["suite"] == "metaworld" and sorted(pretrained["tasks"]) == ["button-press", "door-lock"]
    done = tarp(tmp_path, "transfer", "--env", "metaworld", "--task", "door-unlock",
                "--encoder", str(pretrained["run_id"]), "--steps", "300", "--size", "small",
                "--set", "sac.initial_steps=100", "--set", "eval_every=300", "--set", "eval_episodes=1",
                "--set", "sac.batch_size=16", "--set", "sac.hidden=32", "--threads", "1", "--json", timeout=2400)
    assert done.returncode == 0, done.stderr
    (run,) = json.loads(done.stdout)
    from tarp_core.store import Store

    store = Store(f"sqlite:///{tmp_path / 'runs.db'}")
    record = store.get_run(run["run_id"])
    assert record.status == "completed" and record.suite == "metaworld" and record.parent_id == pretrained["run_id"]
    steps, values = store.metric_series([run["run_id"]], "eval/return")[run["run_id"]]
    assert list(steps) == [0, 300] and np.all(np.isfinite(values))
