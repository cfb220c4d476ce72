"""A PostgreSQL restart under a running transfer loses no row and no run (issue 35, item 5): the run keeps
its rows buffered while the server is away, retries with backoff, and ends with the rows of an
uninterrupted run. A real server on 127.0.0.1, stopped and started again on its port."""

import os
import subprocess
import sys
import time

from postgres_fixtures import postgres_server  # noqa: F401 - fixture
from tarp_core.store import Store

from helpers import REPO

ARGS = ["transfer", "--encoder", "oracle", "--steps", "3000", "--set", "sac.initial_steps=200", "--set",
        "eval_every=500", "--set", "eval_episodes=1", "--set", "sac.batch_size=16", "--set", "sac.hidden=32",
        "--set", "log_every=5", "--set", "episode_steps=50", "--distractors", "none", "--threads", "1"]


def transfer(url, cwd):
    env = dict(os.environ, MUJOCO_GL="egl", TARP_DB=url, PYTHONPATH=str(REPO))
    return subprocess.Popen([sys.executable, "-m", "tarp_cli", *ARGS], cwd=cwd, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def rows(url):
    store = Store(url)
    [run] = store.list_runs(kind="transfer")
    return run, sorted((m.step, m.key, m.value) for m in store.metrics(run.id))


def test_a_server_restart_under_a_transfer_loses_nothing(postgres_server, tmp_path):  # noqa: F811
    names = [f"tarp_restart_{os.getpid()}_{n}" for n in ("whole", "restarted")]
    whole_url, restarted_url = (postgres_server.create_database(name) for name in names)
    (tmp_path / "a").mkdir(), (tmp_path / "b").mkdir()
    whole = transfer(whole_url, tmp_path / "a")
    assert whole.wait(timeout=600) == 0, whole.stderr.read().decode()[-2000:]

    running = transfer(restarted_url, tmp_path / "b")
    deadline = time.time() + 300
    while True:  # until the run has logged its first rows
        assert running.poll() is None, running.stderr.read().decode()[-2000:]
        assert time.time() < deadline
        try:
            if rows(restarted_url)[1]:
                break
        except ValueError:
            pass  # no run yet
        time.sleep(0.5)
    port = postgres_server.port
    postgres_server.stop()
    try:
        time.sleep(8)  # the transfer logs on while the server is away
    finally:  # the session's other tests use the server too
        postgres_server.start(port=port)
    assert running.wait(timeout=600) == 0, running.stderr.read().decode()[-2000:]
    run, got = rows(restarted_url)
    reference, expected = rows(whole_url)
    assert run.status == reference.status == "completed"
    assert got == expected and len(got) > 50
    for name in names:
        postgres_server.drop_database(name)
