"""A full disk as one clean error, found before a write that would fail half way (DESIGN.md, "Security rules").

    ensure_space(path, needed_bytes)   # DiskFull (an OSError, errno ENOSPC) when the filesystem of `path`
                                       # has less than that free

HDF5 does not survive a write that runs out of space: h5py reported "No space left on device" and then
the process died in its cleanup (a segmentation fault, exit 139), its run left `running`. So writers
ask first: a dataset before each episode (its uncompressed size, an upper bound of what LZF writes), a
checkpoint before it is saved. What was written before stays whole (a dataset's finished episodes, the
last checkpoint), for --resume once there is room.
"""

import errno
import os
from pathlib import Path

MARGIN_BYTES = 4 * 2 ** 20  # HDF5 metadata, the checkpoint's container: a little more than the payload


class DiskFull(OSError):
    def __init__(self, path, needed: int, free: int):
        super().__init__(errno.ENOSPC, f"no space left on the device of {path}: {needed / 2 ** 20:.1f} MiB "
                                       f"needed, {free / 2 ** 20:.1f} MiB free; free some and run it again "
                                       "(--resume continues where it stopped)")

    def __str__(self) -> str:  # the message alone, without OSError's "[Errno 28]"
        return self.strerror


def free_bytes(path) -> int:
    """Free bytes for this user on the filesystem that holds `path` (or its nearest existing folder)."""
    where = Path(path)
    while not where.exists() and where != where.parent:
        where = where.parent
    stats = os.statvfs(where)
    return stats.f_bavail * stats.f_frsize


def ensure_space(path, needed: int) -> None:
    free = free_bytes(path)
    if free < needed + MARGIN_BYTES:
        raise DiskFull(path, needed + MARGIN_BYTES, free)
