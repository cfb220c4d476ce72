"""Start, reset and close doom envs one after another in one process that holds what a test run's process
holds (numpy, scipy, torch, Ray) with a busy BLAS thread beside, and report any start slower than `--slow`
seconds: a try at the rare hung `init()` that CI met twice (docs/results.md, "A ViZDoom engine that stops
answering"). The watchdog's start limit is lowered to `--limit` so that a hang ends the run quickly.

    MUJOCO_GL=egl python scripts/doom_start_stress.py --starts 1500
"""

import argparse
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing


def _busy_blas() -> None:
    import numpy as np

    x = np.ones((64, 64))
    while True:
        x = x @ x / 64.0
        time.sleep(0.001)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--starts", type=int, default=500, help="envs to start, reset and close (default 500)")
    parser.add_argument("--slow", type=float, default=2.0, help="report a start slower than this, in s (default 2)")
    parser.add_argument("--limit", type=float, default=20.0, help="the watchdog's start limit, in s (default 20)")
    args = parser.parse_args()

    import ray  # noqa: F401 - loaded, as the test run's process has it loaded
    import scipy.fft  # noqa: F401
    import torch

    from tarp_core.envs import doom_engine, make

    torch.set_num_threads(1)
    doom_engine.START_LIMIT_S = args.limit
    threading.Thread(target=_busy_blas, daemon=True).start()
    began, slow = time.time(), 0
    for i in range(args.starts):
        started = time.time()
        env = make("doom", "frags", seed=i)
        env.reset(seed=i)
        env.close()
        if time.time() - started > args.slow:
            slow += 1
            print(f"start {i}: {time.time() - started:.1f} s", flush=True)
        if i % 100 == 0:
            print(f"{i} started, {time.time() - began:.0f} s", flush=True)
    print(f"{args.starts} starts in {time.time() - began:.0f} s; {slow} slower than {args.slow:g} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
