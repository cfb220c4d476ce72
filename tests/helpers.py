"""Pieces shared by the tests: the tiny square datasets, a stand-in store run, the CLI in a fresh process."""

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from test_offline_data import square_episode, write_squares

__all__ = ["SMALL", "Recorder", "one_thread", "pretrain_squares", "run_tarp", "square_episode", "walker_recipe",
           "write_squares"]

REPO = Path(__file__).resolve().parents[1]


def pretrain_squares(root: Path, seed: int = 0, rewards: bool = True) -> Path:
    """<root>/datasets/dmc/<task>-expert.h5 of the three dmc pretrain tasks (tiny square episodes)."""
    folder = Path(root) / "datasets" / "dmc"
    for i, task in enumerate(("stand", "walk", "walk_back")):
        write_squares(folder / f"{task}-expert.h5", task, episodes=2, steps=6, seed=seed + i, rewards=rewards)
    return folder


def run_tarp(cwd, *args, timeout=600):
    """`tarp ARGS` in a fresh process in `cwd`, with the store cwd/runs.db; the CompletedProcess."""
    env = dict(os.environ, TARP_DB=f"sqlite:///{Path(cwd) / 'runs.db'}")
    env["PYTHONPATH"] = str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")
    return subprocess.run([sys.executable, "-m", "tarp_cli", *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=timeout)

SMALL = 32  # 32x32 square frames keep the learning tests fast


class Recorder:
    """A stand-in for a store run that keeps what the trainer logs.

    `id` ends up as the encoder checkpoint's run_id (test_objectives checks it is 1).
    """

    id = 1

    def __init__(self):
        self.logs, self.checkpoint = [], None

    def log(self, step, metrics):
        self.logs.append((step, dict(metrics)))

    def set_checkpoint(self, path):
        self.checkpoint = path

    def add_artifact(self, kind, path):
        pass

    def first(self, key):
        """The value of `key` at the first logged step."""
        return self.logs[0][1][key]


@pytest.fixture
def one_thread():
    """Torch on one thread for the test, restored after (a module makes it autouse with a wrapper fixture)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def walker_recipe(methods, encoders, scales: str = "") -> str:
    """A recipe file's text: walker expert data of the pretraining tasks, `methods` pretrained on it and
    transferred to run with `encoders` ("pretrained", "scratch", ...); `scales` adds TOML (a [scales.tiny])."""
    return f"""
description = "A small walker study for a test."
figure = "test"
suite = "dmc"
plot = "transfer"

[[data]]
name = "expert"
tasks = "pretrain"
policy = "expert"

[[pretrain]]
methods = {list(methods)!r}
data = "expert"

[transfer]
encoders = {list(encoders)!r}
tasks = "target"
{scales}
""".replace("'", '"')


def kill_after_checkpoints(command, cwd, env, count: int = 1, jitter_s: float = 1.5, timeout_s: float = 300) -> None:
    """Start `command` in `cwd` and SIGKILL it at a random moment after `count` transfer resume
    checkpoints (checkpoints/*/resume.pt) exist; fails with its stderr when it ends before."""
    import random
    import signal
    import time

    from tarp_core.rl.resume_state import RESUME_FILE

    process = subprocess.Popen(command, cwd=cwd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + timeout_s
    while len(list(Path(cwd).glob(f"checkpoints/*/{RESUME_FILE}"))) < count:
        assert process.poll() is None, process.stderr.read().decode()[-2000:]
        assert time.time() < deadline
        time.sleep(0.05)
    time.sleep(random.uniform(0.0, jitter_s))  # somewhere after the checkpoint
    process.send_signal(signal.SIGKILL)
    process.wait()
