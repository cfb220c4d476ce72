"""Spawned workers end when the process that started them is killed with SIGKILL."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

# A parent that starts one spawned worker the way tarp does (a recipe's process pool, or a collection
# worker that ignores SIGINT), then sleeps until it is killed.
PARENT = '''
import multiprocessing, os, signal, sys, time
from concurrent.futures import ProcessPoolExecutor
from tarp_core.workers import exit_with_parent

def busy(marker):
    open(f"{marker}.{os.getpid()}.pid", "w").close()
    try:
        while True:
            time.sleep(0.05)
    except KeyboardInterrupt:  # what a run in progress sees: it records itself interrupted
        open(f"{marker}.interrupted", "w").close()
        raise

def collection_worker(marker):
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    exit_with_parent(interrupt=False, poll_s=0.2)
    busy(marker)

if __name__ == "__main__":
    ctx = multiprocessing.get_context("spawn")
    marker = sys.argv[2]
    if sys.argv[1] == "pool":
        pool = ProcessPoolExecutor(1, mp_context=ctx, initializer=exit_with_parent, initargs=(True, 0.2, 5.0))
        pool.submit(busy, marker)
    else:
        ctx.Process(target=collection_worker, args=(marker,)).start()
    time.sleep(600)
'''


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state != "Z"  # a zombie has exited; only its parent (now init) has not reaped it


def _wait_for(condition, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.1)
    return condition()


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads process states from /proc")
@pytest.mark.parametrize("kind", ["pool", "collection"])
def test_a_worker_ends_when_its_parent_is_killed(tmp_path, kind):
    script = tmp_path / "parent.py"
    script.write_text(PARENT)
    marker = tmp_path / "worker"
    parent = subprocess.Popen([sys.executable, str(script), kind, str(marker)], cwd=tmp_path)
    try:
        assert _wait_for(lambda: list(tmp_path.glob("worker.*.pid")), 60), "the worker never started"
        worker = int(next(tmp_path.glob("worker.*.pid")).name.split(".")[1])
        assert _alive(worker)
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait()
        assert _wait_for(lambda: not _alive(worker), 20), "the worker outlived its killed parent"
        # The pool worker was interrupted first (its run records itself); the collection worker,
        # which ignores SIGINT, just exits.
        assert (tmp_path / "worker.interrupted").exists() == (kind == "pool")
    finally:
        if parent.poll() is None:
            parent.kill()
        for pid_file in tmp_path.glob("worker.*.pid"):
            pid = int(pid_file.name.split(".")[1])
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)


def test_a_command_started_with_sigint_ignored_still_stops_on_sigint(tmp_path):
    """`nohup tarp ... &` from a script starts tarp with SIGINT ignored; `kill -INT` must still end the
    command cleanly, its run recorded as interrupted (not left running until the machine goes)."""
    import json
    import subprocess
    import sys

    repo = Path(__file__).resolve().parents[1]
    # PYTHONFAULTHANDLER: a command that does not stop is sent SIGABRT, which prints every thread's stack.
    env = dict(os.environ, TARP_DB=f"sqlite:///{tmp_path / 'runs.db'}", MUJOCO_GL="egl", PYTHONFAULTHANDLER="1",
               PYTHONPATH=str(repo) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    command = [sys.executable, "-m", "tarp_cli", "collect", "--tasks", "walk", "--policy", "random",
               "--episodes", "200", "--distractors", "none"]
    stderr_path = tmp_path / "stderr.txt"  # a file, not a pipe nobody reads while the command runs
    with open(stderr_path, "w") as stderr:
        process = subprocess.Popen(command, cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=stderr,
                                   preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        assert _wait_for(lambda: list(tmp_path.rglob("*.h5.partial")) or process.poll() is not None, 120)
        assert process.poll() is None, stderr_path.read_text()[-2000:]
        process.send_signal(signal.SIGINT)
        try:
            code = process.wait(timeout=60)
        except subprocess.TimeoutExpired:
            process.send_signal(signal.SIGABRT)
            process.wait(timeout=30)
            pytest.fail("the command did not stop within 60 s of SIGINT; its threads' stacks:\n"
                        + stderr_path.read_text()[-6000:])
        assert code == 130, stderr_path.read_text()[-2000:]
    finally:
        if process.poll() is None:
            process.kill()
    listed = subprocess.run([sys.executable, "-m", "tarp_cli", "runs", "list", "--json"], cwd=tmp_path, env=env,
                            capture_output=True, text=True, timeout=120)
    assert [r["status"] for r in json.loads(listed.stdout)] == ["interrupted"]


# ---- WorkerProcess: the one worker of collections and lockstep members ---------------------------------

def _double_until_told(conn):
    """A WorkerProcess target: answers each command x with 2x; "bad", "boom" and "die" fail as their names say."""
    from tarp_core.errors import BadInput
    from tarp_core.workers import answer

    def work(x):
        if x == "bad":
            raise BadInput("a worker's bad input")
        if x == "boom":
            raise ValueError("boom")
        if x == "die":
            os._exit(3)
        return 2 * x

    while (command := conn.recv()) is not None:
        conn.send(answer(work, command))


def test_a_worker_process_answers_raises_and_dies_as_the_parent_sees_it():
    import multiprocessing

    from tarp_core.errors import BadInput
    from tarp_core.workers import WorkerDied, WorkerProcess

    worker = WorkerProcess(multiprocessing.get_context("spawn"), _double_until_told, (), name="test worker")
    try:
        worker.send(21)
        assert worker.recv() == 42
        worker.send("bad")
        with pytest.raises(BadInput, match="^a worker's bad input$"):  # the worker's BadInput, as one
            worker.recv()
        worker.send("boom")
        with pytest.raises(RuntimeError, match="test worker failed: ValueError: boom") as err:
            worker.recv()
        assert "Traceback" in str(err.value)  # where it failed, in the worker
        worker.send("die")
        with pytest.raises(WorkerDied, match=r"test worker died \(exit code 3\)"):
            worker.recv()
    finally:
        worker.close(timeout=1)
    assert not worker.process.is_alive()


def test_the_grace_to_record_an_interruption_outlasts_two_waits_on_a_busy_store():
    # A lane's last write may wait out the SQLite busy timeout more than once (liveness.retrying); the
    # grace it gets after its parent died must cover that, or its run is left "running" (abandoned).
    from tarp_core.store.engine import BUSY_TIMEOUT_S
    from tarp_core.workers import GRACE_S

    assert GRACE_S > 2 * BUSY_TIMEOUT_S


def test_a_recipe_sent_sigterm_interrupts_its_workers_and_ends(tmp_path):
    """SIGTERM to a recipe's process alone (`kill <pid>`, a scheduler's stop) reaches its pool's workers as
    an interruption: their runs are recorded interrupted (the next `experiment run` continues them) and
    the command ends, instead of waiting for jobs that may have an hour to go."""
    from helpers import walker_recipe
    from tarp_core.store import Store

    recipe = tmp_path / "long.toml"
    recipe.write_text(walker_recipe(["tarp-bc", "atc"], ["pretrained"], "[scales.tiny]\npretrain_steps = 1000000"))
    repo = Path(__file__).resolve().parents[1]
    env = dict(os.environ, TARP_DB=f"sqlite:///{tmp_path / 'runs.db'}", MUJOCO_GL="egl", PYTHONFAULTHANDLER="1",
               PYTHONPATH=str(repo) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    command = [sys.executable, "-m", "tarp_cli", "experiment", "run", str(recipe), "--scale", "tiny",
               "--workers", "2", "--root", str(tmp_path)]
    stderr_path = tmp_path / "stderr.txt"
    with open(stderr_path, "w") as stderr:
        process = subprocess.Popen(command, cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=stderr,
                                   start_new_session=True)  # its own group: a hang dumps every process's stacks
    store = Store(f"sqlite:///{tmp_path / 'runs.db'}")

    def both_pretraining():
        return process.poll() is not None or (
            (tmp_path / "runs.db").exists()
            and [r.status for r in store.list_runs(kind="pretrain")] == ["running", "running"])

    try:
        assert _wait_for(both_pretraining, 300) and process.poll() is None, stderr_path.read_text()[-2000:]
        process.send_signal(signal.SIGTERM)
        try:
            code = process.wait(timeout=120)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGABRT)  # PYTHONFAULTHANDLER: the parent's and the workers' stacks
            process.wait(timeout=30)
            time.sleep(2)
            pytest.fail("the recipe did not end within 120 s of SIGTERM:\n" + stderr_path.read_text()[-12000:])
        assert code == 130, stderr_path.read_text()[-2000:]
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
    assert [r.status for r in store.list_runs(kind="pretrain")] == ["interrupted", "interrupted"]
