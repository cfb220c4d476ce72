"""The C allocator's policy for tarp's processes: keep freed memory for reuse.

Every training step allocates the same large tensors again (a float batch of 128 stacks of 9x64x64
pixels is 19 MB; pred-o's sequences 132 MB). glibc hands allocations above its mmap threshold to
fresh mmap()s and unmaps them on free, and trims the heap's top back to the kernel, so each step
page-faults all of those pages in again (and the kernel zeroes them). In a virtual machine a page
fault is dear: measured on this project's 2-core VM (docs/results.md, "The heavy paths"), one
pred-o step took 1.45 s with glibc's defaults and 0.73 s with mmap off and trimming off, a vae step
0.22 s against 0.14 s, a scratch SAC update 66 ms against 62 ms, with no change to what is computed.

`keep_freed_memory()` sets that policy (mallopt M_MMAP_MAX 0, M_TRIM_THRESHOLD 2 GiB - 1): freed
blocks stay in the process and the next step reuses them. The cost is that a process keeps its peak
heap until it ends. Entry points call it (the CLI, each job of an executor, the benchmarks) before
the work allocates; `TARP_MALLOC=system` keeps glibc's defaults. It does nothing off glibc.
"""

import ctypes
import ctypes.util
import os

M_TRIM_THRESHOLD = -1
M_MMAP_MAX = -4
TRIM_THRESHOLD = 2 ** 31 - 1  # mallopt takes an int
ENV = "TARP_MALLOC"

_applied = None


def keep_freed_memory() -> bool:
    """Turn glibc's mmap and heap trimming off for this process; True when the policy is in force.
    Idempotent; returns False with `TARP_MALLOC=system` or where the C library is not glibc."""
    global _applied
    if _applied is not None:
        return _applied
    _applied = False
    if os.environ.get(ENV, "").strip().lower() == "system":
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc (macOS, musl without mallopt): keep its defaults
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    _applied = bool(mallopt(M_MMAP_MAX, 0)) and bool(mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD))
    return _applied
