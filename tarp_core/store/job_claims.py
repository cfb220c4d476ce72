"""Job claims: two runners of one recipe share its jobs. A claim is a row per job key with its owner and a
lease; a runner renews its claims and a dead runner's expire (liveness.CLAIM_LEASE_S). `Store` has these
methods (a mixin over its writer connection, `_write`)."""

import os
import socket
from datetime import timedelta
from typing import Iterable, Optional

from sqlalchemy import delete, select, update

from tarp_core.store import liveness
from tarp_core.store.sql import CLAIMS, aware, insert_once


class JobClaims:
    def claim_job(self, key: str, owner: str, lease_s: Optional[float] = None) -> Optional[str]:
        """Claim job `key` for `owner` until `lease_s` from now. None when the claim is the caller's
        (new, renewed, or taken over from a claim whose lease ran out); otherwise who holds it, in
        words. One transaction that holds the row, so of two runners claiming at once one wins."""
        now = liveness.now()
        lease_s = liveness.CLAIM_LEASE_S if lease_s is None else lease_s
        row = {"key": str(key), "owner": str(owner), "host": socket.gethostname(), "pid": os.getpid(),
               "claimed_at": now, "lease_until": now + timedelta(seconds=float(lease_s))}
        with self._write() as conn:
            insert_once(conn, CLAIMS, [row], select(CLAIMS.c.key).where(CLAIMS.c.key == row["key"]), ("key",))
            held = conn.execute(select(CLAIMS).where(CLAIMS.c.key == row["key"]).with_for_update()).first()
            if held.owner != row["owner"] and aware(held.lease_until) > now:
                return f"{held.host} pid {held.pid} (lease until {aware(held.lease_until):%H:%M:%S} UTC)"
            values = {k: v for k, v in row.items() if k != "key" and not (k == "claimed_at" and held.owner == owner)}
            conn.execute(update(CLAIMS).where(CLAIMS.c.key == row["key"]).values(**values))
        return None

    def renew_claims(self, keys: Iterable[str], owner: str, lease_s: Optional[float] = None) -> int:
        """Push the leases of `owner`'s claims on `keys` forward; returns how many it still held."""
        until = liveness.now() + timedelta(seconds=float(liveness.CLAIM_LEASE_S if lease_s is None else lease_s))
        with self._write() as conn:
            return int(conn.execute(update(CLAIMS).where(CLAIMS.c.key.in_([str(k) for k in keys]),
                                                         CLAIMS.c.owner == str(owner))
                                    .values(lease_until=until)).rowcount)

    def release_claims(self, keys: Iterable[str], owner: str) -> None:
        """Drop `owner`'s claims on `keys` (another owner's claims are left alone)."""
        with self._write() as conn:
            conn.execute(delete(CLAIMS).where(CLAIMS.c.key.in_([str(k) for k in keys]), CLAIMS.c.owner == str(owner)))
