"""The store under 8 writers at once: metric rows/s and wall time, SQLite file and PostgreSQL, side by side.

Each writer is its own process (tests/store_load_writer.py, the same load as tests/test_store_load.py,
at a larger size): all start, wait for one signal, open the store together, then each writes RUNS
runs of STEPS steps x 2 metric rows, with the store's default batch of 200 rows per transaction, a
heartbeat every 50 steps, a tag and a shared dataset per run. The store is created (migrated) before
the writers start, so the figures are of the writing (the test covers writers migrating a fresh store
together). The clock runs from the signal to the last writer's end (process start-up left out);
"open_s" is the slowest writer's time to open its store.

SQLite: a file in a temporary folder (WAL, synchronous=NORMAL: tarp's settings). PostgreSQL: a
throwaway server on 127.0.0.1 (tarp_core.store.local_postgres, durable settings: fsync and synchronous
commit on) in a temporary folder. Both stores run in the same invocation, alternating REPEATS times,
and the JSON gives each one's best and median, and PostgreSQL's rate as a ratio of SQLite's.

    python benchmarks/store_load.py                     # 8 writers x 3 runs x 500 steps, 3 repeats
    python benchmarks/store_load.py --steps 2000 --repeats 1
"""

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # run from a checkout without installing

from tarp_core.store.local_postgres import LocalPostgres, PostgresUnavailable  # noqa: E402

WRITER = ROOT / "tests" / "store_load_writer.py"


def one_load(url: str, folder: Path, writers: int, runs: int, steps: int, flush_rows: int) -> dict:
    from tarp_core.store import Store

    folder.mkdir(parents=True)
    Store(url).close()  # created and migrated before the clock starts
    procs = [subprocess.Popen([sys.executable, str(WRITER), url, str(folder), str(w), str(runs), str(steps),
                               str(flush_rows)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for w in range(writers)]
    while len(list(folder.glob("ready-*"))) < writers:
        if any(p.poll() not in (None, 0) for p in procs):
            break
        time.sleep(0.01)
    go = time.time()
    (folder / "go").touch()
    outputs = [p.communicate(timeout=600) for p in procs]
    failed = [f"writer {i}: {err.strip().splitlines()[-1] if err.strip() else p.returncode}"
              for i, (p, (_, err)) in enumerate(zip(procs, outputs)) if p.returncode != 0]
    if failed:
        raise SystemExit("store load failed: " + "; ".join(failed))
    reports = [json.loads(out) for out, _ in outputs]
    rows = writers * runs * steps * 2
    wall = max(r["ended"] for r in reports) - go
    return {"wall_s": round(wall, 3), "rows_per_s": round(rows / wall, 1),
            "open_s": round(max(r["opened"] for r in reports) - go, 3)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--writers", type=int, default=8)
    parser.add_argument("--runs", type=int, default=3, help="runs per writer")
    parser.add_argument("--steps", type=int, default=500, help="steps per run (2 metric rows each)")
    parser.add_argument("--flush-rows", type=int, default=200, help="rows per write transaction")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)

    work = Path(tempfile.mkdtemp(prefix="tarp-store-load-"))
    os.chmod(work, 0o711)  # the PostgreSQL server runs as user postgres when we are root
    server = LocalPostgres(work / "postgres", durable=True)
    try:
        try:
            server.start()
        except PostgresUnavailable as err:
            print(f"PostgreSQL left out: {err}", file=sys.stderr)
            server = None
        results = {"sqlite": [], "postgresql": []}
        for repeat in range(args.repeats):
            for name in results:
                if name == "postgresql" and server is None:
                    continue
                folder = work / f"{name}-{repeat}"
                url = (f"sqlite:///{folder}/runs.db" if name == "sqlite"
                       else server.create_database(f"load_{repeat}"))
                results[name].append(one_load(url, folder, args.writers, args.runs, args.steps, args.flush_rows))
        report = {"writers": args.writers, "runs_per_writer": args.runs, "steps_per_run": args.steps,
                  "metric_rows": args.writers * args.runs * args.steps * 2, "rows_per_transaction": args.flush_rows,
                  "cpu_cores": os.cpu_count(), "stores": {}}
        for name, loads in results.items():
            if not loads:
                continue
            rates = [load["rows_per_s"] for load in loads]
            report["stores"][name] = {
                "rows_per_s_best": max(rates), "rows_per_s_median": round(statistics.median(rates), 1),
                "wall_s_best": min(load["wall_s"] for load in loads),
                "wall_s_median": round(statistics.median(load["wall_s"] for load in loads), 3),
                "repeats": loads}
        if len(report["stores"]) == 2:
            report["postgresql_vs_sqlite_rows_per_s"] = round(
                report["stores"]["postgresql"]["rows_per_s_median"] / report["stores"]["sqlite"]["rows_per_s_median"], 2)
        print(json.dumps(report, indent=2))
    finally:
        if server is not None:
            server.stop()
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
