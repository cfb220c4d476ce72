"""Spawned worker processes that end when the process that started them dies.

A parent killed with SIGKILL (or by the out-of-memory killer) cannot stop its workers, and a worker
busy with a 30-minute transfer or a queue of episodes would otherwise run on, unseen, for hours.
"""

import os
import signal
import threading
import time

PARENT_POLL_S = 2.0
GRACE_S = 30.0  # time for the work in progress to record itself interrupted before a hard exit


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
