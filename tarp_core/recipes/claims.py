"""A recipe job is done by one runner at a time: before a job runs, its runner claims the job's key in
the store (a lease its heartbeat renews) and waits while another live runner holds it; then the job's
own reuse check finds the other runner's completed run. A runner that dies leaves claims whose
leases run out, and the next runner takes them over (and resumes the run where its kind can).
"""

import os
import socket
import threading
import time
import uuid
from contextlib import contextmanager
from typing import Callable, Iterable

from tarp_core.store.liveness import CLAIM_LEASE_S

WAIT_POLL_S = 2.0


def new_owner() -> str:
    """A claim owner unique to this process and call: host, pid and a random suffix."""
    return f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:8]}"


@contextmanager
def claimed(store, keys: Iterable[str], lease_s: float = CLAIM_LEASE_S, poll_s: float = WAIT_POLL_S,
            waiting: Callable[[str, str], None] = lambda key, holder: None):
    """Hold the claims of `keys` for the block (taken in sorted order, so two runners never wait on
    each other), renewed every third of the lease, released at the end whatever happens."""
    owner, keys = new_owner(), sorted(set(str(k) for k in keys))
    for key in keys:
        told = False
        while (holder := store.claim_job(key, owner, lease_s)) is not None:
            if not told:
                waiting(key, holder)
                told = True
            time.sleep(poll_s)
    stop = threading.Event()

    def renew():
        while not stop.wait(lease_s / 3):
            try:
                store.renew_claims(keys, owner, lease_s)
            except Exception:  # noqa: BLE001 - a missed renewal is retried; the lease has slack
                pass

    thread = threading.Thread(target=renew, name="tarp-claim-renewal", daemon=True)
    thread.start()
    try:
        yield owner
    finally:
        stop.set()
        thread.join(timeout=5)
        store.release_claims(keys, owner)
