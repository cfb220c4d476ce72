"""How long the store waits, and when a run counts as alive: the heartbeat period, the abandonment age, the
job-claim lease, the patience with a store that is away (retrying), and the clock every record uses (`now`;
tests patch it here)."""

import os
import threading
import time
from datetime import datetime, timezone

# An open run's process writes its heartbeat at least this often (a background thread does it
# when the run logs nothing for that long).
HEARTBEAT_EVERY_S = 10.0
# A run recorded running whose heartbeat is older than this reads as abandoned: three missed
# beats plus a margin for a busy machine and for clock skew between the hosts of one store.
# Read at each query, so a test may patch it; a Store(abandoned_after_s=...) overrides it.
ABANDONED_AFTER_S = float(os.environ.get("TARP_ABANDONED_AFTER_S", 3 * HEARTBEAT_EVERY_S + 30.0))
# A runner renews its job claims every third of this; a dead runner's claims expire after it
# (TARP_CLAIM_LEASE_S). Long enough that when a claim expires, the runs its runner had open already
# read as abandoned (renewed up to a third of the lease before the death, while the run's last
# heartbeat is at most HEARTBEAT_EVERY_S old), so the runner that takes the claim over resumes them.
CLAIM_LEASE_S = float(os.environ.get("TARP_CLAIM_LEASE_S", 1.5 * ABANDONED_AFTER_S + HEARTBEAT_EVERY_S))
# A store the run cannot reach (a database server restarting, a network blip) is waited for this long,
# retried with backoff, before the run fails; its metric rows stay buffered meanwhile (TARP_STORE_OUTAGE_S).
STORE_OUTAGE_S = float(os.environ.get("TARP_STORE_OUTAGE_S", 300.0))
RETRY_FIRST_S, RETRY_MAX_S = 0.5, 16.0


def transient(err: BaseException) -> bool:
    """Whether a store error is the database being away for a while (worth retrying), not a bad request."""
    from sqlalchemy.exc import DBAPIError, InterfaceError, OperationalError

    return isinstance(err, (OperationalError, InterfaceError)) or (
        isinstance(err, DBAPIError) and bool(getattr(err, "connection_invalidated", False)))


EXITING = threading.Event()  # set at interpreter exit: nothing waits for a store that is away any more


def retrying(action):
    """action(), retried with doubling waits while the store is away, for up to STORE_OUTAGE_S (at exit: once;
    a process ending must not wait minutes for a store that is gone, e.g. a test's server stopped)."""
    delay, deadline = RETRY_FIRST_S, time.monotonic() + (0.0 if EXITING.is_set() else STORE_OUTAGE_S)
    while True:
        try:
            return action()
        except Exception as err:  # noqa: BLE001 - only transient ones are retried
            if not transient(err) or time.monotonic() + delay > deadline:
                raise
            time.sleep(delay)
            delay = min(2 * delay, RETRY_MAX_S)


def now() -> datetime:
    return datetime.now(timezone.utc)
