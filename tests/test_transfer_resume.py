"""Seed-batched transfers: a seed's run does not depend on its batch, and a transfer killed with SIGKILL
continues from its last checkpoint to exactly the rows of an uninterrupted run."""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from helpers import REPO, kill_after_checkpoints, one_thread  # noqa: F401 - fixture
from tarp_core.errors import BadInput
from tarp_core.rl.resume_state import RESUME_FILE
from tarp_core.runs.transfer import TransferSpec, resume, run
from tarp_core.runs.transfer.learners import checkpoint_folder
from tarp_core.store import Store
from tarp_core.encoders import load_weights

TINY = {"steps": 400, "sac.initial_steps": 100, "eval_every": 200, "eval_episodes": 1, "sac.hidden": 32,
        "sac.batch_size": 16, "episode_steps": 30, "log_every": 1}
CLI_TINY = ["--steps", "900", "--set", "sac.initial_steps=100", "--set", "eval_every=300", "--set", "eval_episodes=1",
            "--set", "episode_steps=35", "--set", "sac.batch_size=16", "--set", "sac.hidden=32",
            "--set", "checkpoint_every=100", "--set", "log_every=5", "--distractors", "none", "--threads", "1"]


@pytest.fixture(autouse=True)
def _one_thread(one_thread):  # noqa: F811
    yield


def rows(store, run_id):
    return sorted((m.step, m.key, m.value) for m in store.metrics(run_id))


def transfer_seeds(store, workspace, source, seeds, overrides=TINY):
    """The run ids of one transfer of `seeds` through the run layer (the SAC preset at size small)."""
    spec = TransferSpec("dmc", source, task="run", seeds=tuple(seeds), distractors="none", overrides=overrides,
                        workspace=workspace)
    return [outcome.run_id for outcome in run(spec, store)]


def first_rows(store, run_id, key_prefix, count):
    return [r for r in rows(store, run_id) if r[1].startswith(key_prefix)][:count]


@pytest.mark.parametrize("source", ["oracle", "scratch"])
def test_a_seed_learns_the_same_alone_and_in_a_batch(tmp_path, source):
    store = Store(f"sqlite:///{tmp_path}/runs.db")
    batch = transfer_seeds(store, tmp_path, source, [0, 1, 2])
    alone = transfer_seeds(store, tmp_path, source, [1])
    assert [store.get_run(i).seed for i in batch] == [0, 1, 2]
    # The same env seeds, warm-up actions and evaluation seeds: the first evaluation and the first
    # updates' losses agree within float tolerance (oracle and frozen features: exactly).
    in_batch, by_itself = rows(store, batch[1]), rows(store, alone[0])
    assert [r[:2] for r in in_batch] == [r[:2] for r in by_itself]
    first = [r for r in in_batch if r[1] == "eval/return"][0], [r for r in by_itself if r[1] == "eval/return"][0]
    assert first[0] == first[1]
    losses = first_rows(store, batch[1], "sac/critic_loss", 20), first_rows(store, alone[0], "sac/critic_loss", 20)
    assert torch.allclose(torch.tensor([v for *_, v in losses[0]]), torch.tensor([v for *_, v in losses[1]]),
                          rtol=1e-5, atol=1e-6)
    if source == "oracle":
        assert in_batch == by_itself
    # Different seeds of one batch learn differently (their own envs, noise and initial weights).
    assert rows(store, batch[0]) != rows(store, batch[1])


def _cli(cwd, *args):
    env = dict(os.environ, TARP_DB=f"sqlite:///{Path(cwd) / 'runs.db'}", MUJOCO_GL="egl")
    env["PYTHONPATH"] = str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")
    return [sys.executable, "-m", "tarp_cli", "transfer", *args], env


@pytest.mark.parametrize("lanes", [1, 2])
def test_a_transfer_killed_with_sigkill_resumes_to_the_rows_of_an_uninterrupted_one(tmp_path, lanes):
    """Two seeds in one batch (lanes 1: the process killed is the learner) or in two lanes (the lanes notice
    their parent gone and record themselves interrupted); resumed, each run in the batch it trained in."""
    args = ["--encoder", "scratch", "--seeds", "3,4", "--lanes", str(lanes), *CLI_TINY]
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    whole.mkdir(), killed.mkdir()
    command, env = _cli(whole, *args)
    subprocess.run(command, cwd=whole, env=env, check=True, capture_output=True, timeout=600)

    command, env = _cli(killed, *args)
    kill_after_checkpoints(command, killed, env, count=2, jitter_s=1.5)

    store = Store(f"sqlite:///{killed}/runs.db")
    # The lanes notice their parent gone within a poll and record themselves interrupted; one caught where it
    # cannot (its 30 s grace ran out on a loaded machine: seen once on CI) reads abandoned once its heartbeat
    # is old. Either way nothing runs on: wait until no run of the killed transfer reads running.
    deadline = time.time() + 180
    while lanes > 1 and any(r.status == "running" for r in store.list_runs(kind="transfer")):
        assert time.time() < deadline, "the lanes of a killed transfer did not end"
        time.sleep(0.2)
    runs = Store(f"sqlite:///{killed}/runs.db", abandoned_after_s=0.0).list_runs(kind="transfer")
    allowed = {"abandoned"} if lanes == 1 else {"interrupted", "abandoned"}
    assert len(runs) == 2 and {r.status for r in runs} <= allowed, [r.status for r in runs]
    # Resumed as a user would, in a fresh process like the uninterrupted run's (this test process has
    # run hundreds of tests by now; its numerics need not match a new process's to the last bit).
    command, env = _cli(killed, "--resume", ",".join(str(r.id) for r in runs), "--threads", "1", "--json")
    env["TARP_ABANDONED_AFTER_S"] = "0"
    resumed = subprocess.run(command, cwd=killed, env=env, capture_output=True, text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert sorted(r["run_id"] for r in json.loads(resumed.stdout)) == [r.id for r in runs]
    reference = Store(f"sqlite:///{whole}/runs.db")
    by_seed = {r.seed: r for r in reference.list_runs(kind="transfer")}  # lanes open their runs in any order
    for run in runs:
        ref = by_seed[run.seed]
        assert store.get_run(run.id).status == "completed"
        assert store.get_run(run.id).config["seed_batch"] == 3 - lanes
        assert rows(store, run.id) == rows(reference, ref.id)
        assert not (checkpoint_folder(killed / "checkpoints", store, run.id) / RESUME_FILE).exists()


def test_damaged_or_foreign_checkpoints_are_refused_and_the_run_is_untouched(tmp_path):
    store = Store(f"sqlite:///{tmp_path}/runs.db", abandoned_after_s=0.0)
    overrides = dict(TINY, checkpoint_every=100)
    run_id = transfer_seeds(store, tmp_path, "oracle", [0], overrides)[0]
    with pytest.raises(BadInput, match="completed"):
        resume([run_id], store, str(tmp_path))

    # A run of the same store that stopped, with a truncated checkpoint: refused, and not reopened.
    run = store.start_run("transfer", method="oracle", suite="dmc", task="run", seed=0,
                          config=store.get_run(run_id).config)
    run.finish("interrupted")
    folder = checkpoint_folder(tmp_path / "checkpoints", store, run.id)
    folder.mkdir(parents=True)
    (folder / RESUME_FILE).write_bytes(b"PK\x03\x04 not a whole file")
    before = store.get_run(run.id)
    with pytest.raises(BadInput, match="not a readable transfer checkpoint"):
        resume([run.id], store, str(tmp_path))
    assert store.get_run(run.id).status == before.status == "interrupted"

    # Another store's checkpoint in this run's folder: refused by its identity.
    other = Store(f"sqlite:///{tmp_path}/other.db")
    transfer_seeds(other, tmp_path / "other", "oracle", [0], overrides)
    saved = load_weights(next((tmp_path / "other" / "checkpoints").glob("*/agent.pt")))
    torch.save({"format": 1, "identity": saved["identity"], "sac": {}, "env_steps": 100}, folder / RESUME_FILE)
    with pytest.raises(BadInput, match="belongs to run"):
        resume([run.id], store, str(tmp_path))
    assert store.get_run(run.id).status == "interrupted"
