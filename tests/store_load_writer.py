"""One writer of the store load, run as its own process by tests/test_store_load.py and
benchmarks/store_load.py:

    python tests/store_load_writer.py URL FOLDER WORKER RUNS STEPS [FLUSH_ROWS]

It writes FOLDER/ready-WORKER, waits for FOLDER/go (so that all writers open, and so migrate, the
fresh store at the same moment), then writes RUNS runs of STEPS steps x len(KEYS) metric rows
(flushed every FLUSH_ROWS rows, a heartbeat every 50 steps), each run tagged and using one dataset
file that every writer registers. It prints one JSON line {"worker", "started", "opened", "ended"}
(time.time() seconds; "opened": its store is open, and migrated) and exits 0, or prints the traceback and exits 1. A plain process, not a multiprocessing
child: it imports only the store, as a separate `tarp` command would.
"""

import json
import sys
import time
from pathlib import Path

KEYS = ("loss", "eval/return")


def value(worker: int, run: int, step: int, key_index: int) -> float:
    """What writer `worker` logs for KEYS[key_index] at `step` of its run `run`: unique, so a row
    that went to the wrong run, or twice, shows."""
    return worker * 1e6 + run * 1e4 + step + key_index / 10


def write(url: str, folder: Path, worker: int, runs: int, steps: int, flush_rows: int = 40) -> dict:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from tarp_core.store import Store

    if url.startswith("postgres"):  # the driver loads before the signal, as tarp_core.store did
        import sqlalchemy.dialects.postgresql.psycopg  # noqa: F401
    (folder / f"ready-{worker}").touch()
    deadline = time.monotonic() + 120
    while not (folder / "go").exists():
        if time.monotonic() > deadline:
            raise TimeoutError("no go signal within 120 s")
        time.sleep(0.005)
    started = time.time()
    store = Store(url, flush_rows=flush_rows, flush_seconds=3600)
    opened = time.time()
    dataset = store.register_dataset(folder / "shared.h5", "dmc", "walk", "expert", 2, 100, 1234, "sha256:00")
    for run_index in range(runs):
        with store.run(kind="transfer", method=f"w{worker}", suite="dmc", task="run", seed=run_index,
                       config={"worker": worker}) as run:
            run.use_dataset(dataset)
            store.tag_run(run.id, {"load": "test", "worker": str(worker)})
            for step in range(steps):
                run.log(step, {key: value(worker, run_index, step, k) for k, key in enumerate(KEYS)})
                if step % 50 == 0:
                    run.heartbeat()
    store.close()
    return {"worker": worker, "started": started, "opened": opened, "ended": time.time()}


if __name__ == "__main__":
    url, folder, worker, runs, steps, *rest = sys.argv[1:]
    print(json.dumps(write(url, Path(folder), int(worker), int(runs), int(steps), *(int(r) for r in rest))))
