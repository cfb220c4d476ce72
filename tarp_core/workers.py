"""Spawned worker processes that end when the process that started them dies.

A parent killed with SIGKILL (or by the out-of-memory killer) cannot stop its workers, and a worker
busy with a 30-minute transfer or a queue of episodes would otherwise run on, unseen, for hours.
"""

import os
import signal
import threading
import time

PARENT_POLL_S = 2.0
# Time for the work in progress to record itself interrupted before a hard exit: longer than two SQLite
# attempts that each wait out the store's busy timeout (tarp_core.store.engine.BUSY_TIMEOUT_S, 30 s), since
# one such wait was a whole 30 s grace (a lane of a killed two-lane transfer once left its run "running").
# A worker that records itself and exits does not wait for it.
GRACE_S = 75.0


def exit_with_parent(interrupt: bool = True, poll_s: float = PARENT_POLL_S, grace_s: float = GRACE_S) -> None:
    """Watch the parent from a daemon thread; once it is gone (this process is re-parented), end.

    With `interrupt`, a SIGINT first raises KeyboardInterrupt in the main thread so a run in progress
    is recorded as interrupted; the process exits `grace_s` later whatever happens. Without it (workers
    that ignore SIGINT and keep no run of their own), the process exits at once. Call it from the main
    thread (a pool initializer, a worker's entry point).
    """
    parent = os.getppid()
    if interrupt and threading.current_thread() is threading.main_thread():
        # A job started with `nohup ... &` inherits SIGINT ignored; the interruption must still land.
        signal.signal(signal.SIGINT, signal.default_int_handler)

    def watch():
        while os.getppid() == parent:
            time.sleep(poll_s)
        if interrupt:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(grace_s)
        os._exit(1)

    threading.Thread(target=watch, name="tarp-exit-with-parent", daemon=True).start()


class WorkerDied(RuntimeError):
    """A worker process ended without answering (killed, crashed)."""


def _serve(conn, target, args) -> None:
    """A WorkerProcess's entry point: the parent handles Ctrl-C and closes it; it ends with its parent."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    exit_with_parent(interrupt=False)
    target(conn, *args)


class WorkerProcess:
    """A spawned process (no forked torch or renderer state) running `target(conn, *args)`, that serves
    commands over a pipe: `send(command)`, `recv()`, `close()`. The target answers each command with
    `conn.send(answer(...))` (see `answer`) and ends on None. `recv` raises the worker's BadInput as a
    BadInput, its other errors as RuntimeError with its traceback, and WorkerDied when it ended without
    answering. The envs of lockstep members (tarp_core.envs.members) and collection's workers
    (tarp_core.runs.collect) are WorkerProcesses."""

    def __init__(self, context, target, args: tuple, name: str):
        self.name = name
        self.conn, child = context.Pipe()
        self.process = context.Process(target=_serve, args=(child, target, args), daemon=True, name=name)
        self.process.start()
        child.close()

    def send(self, command) -> None:
        self.conn.send(command)

    def recv(self):
        try:
            status, value = self.conn.recv()
        except (EOFError, OSError):
            self.process.join(timeout=5)
            raise WorkerDied(f"{self.name} died (exit code {self.process.exitcode})") from None
        if status == "error":
            kind, message, trace = value
            if kind == "BadInput":
                from tarp_core.errors import BadInput

                raise BadInput(message)
            raise RuntimeError(f"{self.name} failed: {kind}: {message}\n{trace}")
        return value

    def close(self, timeout: float = 10.0) -> None:
        """Ask it to end (None), wait up to `timeout`, then kill it."""
        try:
            self.conn.send(None)
        except (BrokenPipeError, OSError):
            pass
        self.process.join(timeout=timeout)
        if self.process.is_alive():
            self.process.kill()
            self.process.join(timeout=5)
        self.conn.close()


def serve(conn, build, handle, close) -> None:
    """A WorkerProcess target's loop: `state = build()` answered first (None, or its error), then each command
    answered with `handle(state, command)` until None, then `close(state)`."""
    built = answer(build)
    conn.send(("ok", None) if built[0] == "ok" else built)
    if built[0] != "ok":
        return
    state = built[1]
    while (command := conn.recv()) is not None:
        conn.send(answer(handle, state, command))
    close(state)


def answer(work, *args):
    """("ok", work(*args)), or ("error", (class name, message, traceback)): what a WorkerProcess target sends."""
    import traceback

    try:
        return "ok", work(*args)
    except Exception as err:  # noqa: BLE001 - reported to the parent, which raises it
        return "error", (type(err).__name__, str(err), traceback.format_exc())
