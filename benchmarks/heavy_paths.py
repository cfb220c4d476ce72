"""The heavy paths at this checkout against another commit, timed alternately in one run.

Each path is the work a study spends its hours on, one torch thread, as `tarp` runs it:
  * pretraining (vae, pred-o, pred-r+o, and the other objectives): the shared trainer on walker
    datasets collected here first, batch 128, the method's defaults (pred-o's and pred-r+o's model as
    88c41ad built it: SAME_MODEL); samples/s;
  * transfer (scratch, finetune, frozen): `walker run` behind the `images` distractors, SAC at the
    default `small` preset, one seed, as `tarp transfer` runs it; env steps/s after the warm-up.
For every path and round, a fresh process runs the path on this checkout's code and another on the
baseline's (a `git archive` of `--baseline`), side by side, one on each core, started together: the
machine's speed drifts by up to 25% between minutes here (a virtual machine), and two processes that
run at the same time see the same drift, as the two lanes of a study do. Each round gives a ratio;
the table shows the median over rounds of each side's rate and of the ratio.
Each process also profiles a few steps after the timed ones and reports the share of the step's
wall time spent outside matmuls and convolutions (their kernels' self time, forward and backward).
Both commits run the same steps from the same seed, so their logged metric rows are compared too:
`rows` is the largest relative difference over the rounds (0 when the rows are equal).

A process applies the allocator policy of the code it runs: the same as that code's entry points
(tarp_core/memory.py where it exists).

Usage: python benchmarks/heavy_paths.py [--baseline 88c41ad] [--paths vae,pred-o,scratch,...]
       [--rounds 3] [--scale 1.0] [--json]
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve()
TASKS = ("stand", "walk", "walk_back")
BATCH = 128
# Steps per path at --scale 1 (warm-up, timed, profiled): about 10-30 s of timed work each on 2 cores.
PRETRAIN_STEPS = {"vae": (3, 60, 4), "pred-o": (2, 16, 2), "pred-r+o": (2, 16, 2), "tarp-bc": (3, 200, 10),
                  "tarp-v": (3, 200, 10), "tarp-cql": (3, 60, 4), "tarp-bisim": (3, 120, 6), "atc": (3, 120, 6)}
# Later defaults of a method that change its model, set back to what 88c41ad built so that both sides time
# the same work: pred-o's and pred-r+o's open-loop rollout with conv skips (issue 34's "as the paper trains
# them") have posterior encoders and a U-Net decoder that 88c41ad's teacher-forced, latent-skip model lacks;
# their later dual step of beta (a scalar: the same work) is set back too, so that the rows compare.
SAME_MODEL = {m: {"pred.rollout": "teacher-forced", "pred.skips": "latent", "pred.beta_update": "beta",
                  "pred.beta_lr": 3e-4} for m in ("pred-o", "pred-r+o")}
TRANSFER = {"scratch": "scratch", "finetune": "encoder", "frozen": "encoder"}
TRANSFER_STEPS = (1000, 400, 3000, 200)  # env steps: random warm-up, warm updates, timed, profiled
DEFAULT_PATHS = ("vae", "pred-o", "pred-r+o", "scratch", "finetune", "frozen", "tarp-bc", "tarp-v", "tarp-cql",
                 "tarp-bisim", "atc")
MATMUL_CONV = ("mm", "addmm", "bmm", "baddbmm", "addbmm", "matmul", "mkldnn_convolution", "convolution_backward",
               "_convolution", "convolution", "slow_conv_transpose2d", "mkldnn_rnn", "mkldnn_rnn_layer",
               "mkldnn_rnn_layer_backward", "_thnn_fused_lstm_cell", "_fused_lstm_cell")


# --- the worker: one path on the code that PYTHONPATH puts first ------------------------------------
class _Rows:
    """A stand-in for a store run that keeps the trainer's logged rows."""

    id, store = None, None

    def __init__(self):
        self.rows = []

    def log(self, step, values):
        self.rows += [(int(step), k, float(v)) for k, v in sorted(values.items()) if k != "samples_per_s"]

    def set_checkpoint(self, path):
        pass

    def add_artifact(self, kind, path):
        pass


class _Clock:
    """A progress callback: times steps, and profiles the `profiled` steps after the timed ones."""

    def __init__(self, start: int, stop: int, profiled_until: int):
        self.start, self.stop, self.until = start, stop, profiled_until
        self.t0 = self.t1 = self.p0 = self.p1 = None
        self.profiler = None

    def __call__(self, phase, done, total, **fields):
        import torch

        now = time.perf_counter()
        if self.t0 is None and done >= self.start:
            self.t0, self.n0 = now, done
        if self.t1 is None and done >= self.stop:
            self.t1, self.n1 = now, done
            self.profiler = torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU])
            self.profiler.start()
            self.p0, self.m0 = time.perf_counter(), done
        if self.profiler is not None and self.p1 is None and done >= self.until:
            self.profiler.stop()
            self.p1, self.m1 = time.perf_counter(), done

    def result(self, per_step: float):
        rate = (self.n1 - self.n0) * per_step / (self.t1 - self.t0)
        inside = sum(e.self_cpu_time_total for e in self.profiler.key_averages()
                     if e.key.replace("aten::", "") in MATMUL_CONV) / 1e6
        return {"rate": rate, "outside_share": 1.0 - inside / (self.p1 - self.p0)}


def _code_setup():
    import torch

    import tarp_core

    torch.set_num_threads(1)
    try:  # the allocator policy of the code under test, as its entry points set it
        from tarp_core.memory import keep_freed_memory
    except ImportError:
        pass
    else:
        keep_freed_memory()
    return str(Path(tarp_core.__file__).resolve().parent.parent)


def worker_pretrain(method: str, data: Path, scale: float, out: Path) -> dict:
    try:
        from tarp_core.objectives import pretrain_config
    except ImportError:  # a baseline from before it moved out of tarp_core.config
        from tarp_core.config import pretrain_config
    from tarp_core.data.offline import OfflineData
    from tarp_core.objectives import OBJECTIVES, make_objective
    from tarp_core.objectives.trainer import train

    code = _code_setup()
    warm, timed, profiled = PRETRAIN_STEPS[method]
    timed = max(3, int(timed * scale))
    steps = warm + timed + profiled
    # The model both commits can build: keys this code declares from SAME_MODEL[method] (a baseline from
    # before a key existed builds that model without it)
    same = {k: v for k, v in SAME_MODEL.get(method, {}).items() if k in OBJECTIVES[method].defaults}
    config = pretrain_config(method, "dmc", {"batch_size": BATCH, "steps": steps, "log_every": 1,
                                             "checkpoint_every": 0, "threads": 1, **same})
    files = sorted(str(p) for p in data.rglob("*.h5"))
    loaded = OfflineData.load(files, frame_stack=3, gamma=OBJECTIVES[method].data_gamma(config))
    import torch

    torch.manual_seed(0)
    objective = make_objective(method, config, loaded.info)
    clock, rows = _Clock(warm, warm + timed, steps), _Rows()
    train(objective, loaded, config, checkpoint_dir=out, run=rows, progress=clock)
    return {**clock.result(BATCH), "unit": "samples/s", "code": code, "rows": rows.rows[:warm + timed]}


def worker_transfer(kind: str, encoder_file: Path, scale: float, out: Path) -> dict:
    from tarp_core.config import sac_config
    try:
        from tarp_core.runs.transfer.learners import train_seeds
    except ImportError:  # a baseline from before the transfer became a package
        from tarp_core.runs.transfer_learners import train_seeds
    from tarp_core.store import Store

    code = _code_setup()
    initial, warm, timed, profiled = TRANSFER_STEPS
    timed = max(200, int(timed * scale) // 2 * 2)
    total = initial + warm + timed + profiled
    overrides = {"steps": total, "sac.initial_steps": initial, "eval_every": 10 * total, "eval_episodes": 1,
                 "eval_episode_steps": 2, "log_every": 50}
    if "sac.augment" in sac_config("dmc"):  # the same work as a baseline from before scratch's random shift
        overrides["sac.augment"] = "none"
    config = sac_config("dmc", size="small", overrides=overrides)
    store = Store(f"sqlite:///{out / 'runs.db'}")
    source = "scratch" if kind == "scratch" else str(encoder_file)
    clock = _Clock(initial + warm, initial + warm + timed, total)
    train_seeds("dmc", "run", source, config, [0], finetune=kind == "finetune", distractors="images", store=store,
                progress=clock, checkpoint_root=out / "checkpoints")
    import sqlite3

    with sqlite3.connect(out / "runs.db") as db:
        rows = db.execute("SELECT step, key, value FROM metrics WHERE step <= ? ORDER BY step, key",
                          (initial + warm + timed,)).fetchall()
    return {**clock.result(1), "unit": "env steps/s", "code": code, "rows": rows}


def worker_main(args) -> None:
    out = Path(args.out)
    if args.worker in TRANSFER:
        result = worker_transfer(args.worker, Path(args.data) / "encoder.pt", args.scale, out)
    else:
        result = worker_pretrain(args.worker, Path(args.data), args.scale, out)
    print("RESULT " + json.dumps(result), flush=True)


# --- the driver ------------------------------------------------------------------------------------
def _start_worker(code: Path, path: str, data: Path, scale: float, folder: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(code), MUJOCO_GL="egl", OMP_NUM_THREADS="1")
    folder.mkdir(parents=True)
    return subprocess.Popen([sys.executable, str(HERE), "--worker", path, "--data", str(data), "--scale", str(scale),
                             "--out", str(folder)], cwd=folder, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _result(proc: subprocess.Popen, code: Path, path: str) -> dict:
    out, err = proc.communicate()
    lines = [line for line in out.splitlines() if line.startswith("RESULT ")]
    if proc.returncode != 0 or not lines:
        raise SystemExit(f"{path} on {code} failed (exit {proc.returncode}):\n{err[-3000:]}")
    result = json.loads(lines[-1][len("RESULT "):])
    if Path(result["code"]).resolve() != code.resolve():
        raise SystemExit(f"the worker imported tarp_core from {result['code']}, not {code}")
    return result


def _median(values):
    values = sorted(values)
    mid = len(values) // 2
    return values[mid] if len(values) % 2 else 0.5 * (values[mid - 1] + values[mid])


def _row_difference(a, b) -> float:
    """Largest relative difference between two lists of (step, key, value) rows (inf if they differ in shape)."""
    if [(s, k) for s, k, _ in a] != [(s, k) for s, k, _ in b]:
        return float("inf")
    return max((abs(x - y) / max(abs(x), abs(y), 1e-8) for (_, _, x), (_, _, y) in zip(a, b)), default=0.0)


def _prepare(root: Path, baseline: str, work: Path) -> tuple:
    checkout = work / f"baseline-{baseline}"
    checkout.mkdir()
    archive = subprocess.run(["git", "-C", str(root), "archive", "--format=tar", baseline],
                             capture_output=True, check=False)
    if archive.returncode != 0:
        raise SystemExit(f"git archive {baseline} failed: {archive.stderr.decode().strip()}")
    subprocess.run(["tar", "-x", "-C", str(checkout)], input=archive.stdout, check=True)
    commit = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", baseline], capture_output=True,
                            text=True, check=True).stdout.strip()
    data = work / "data"
    # The datasets and the frozen/finetuned encoder, made once with this checkout's code (the format is shared).
    script = ("import sys, torch; from pathlib import Path; from tarp_core.runs.collect import collect; "
              "from tarp_core.encoders import save_encoder; from tarp_core.nets import ConvEncoder; d = Path(sys.argv[1]); "
              f"[collect('dmc', t, 'expert', 2, out_dir=d, max_steps=250, seed=i) for i, t in enumerate({TASKS!r})]; "
              "torch.manual_seed(0); save_encoder(d / 'encoder.pt', ConvEncoder(), method='atc')")
    subprocess.run([sys.executable, "-c", script, str(data)], check=True, cwd=work,
                   env=dict(os.environ, PYTHONPATH=str(root), MUJOCO_GL="egl"))
    return checkout, commit, data


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--baseline", default="88c41ad", help="The commit to compare against.")
    parser.add_argument("--paths", default=",".join(DEFAULT_PATHS), help="Comma-separated paths to time.")
    parser.add_argument("--rounds", type=int, default=3, help="Side-by-side rounds per path (median shown).")
    parser.add_argument("--scale", type=float, default=1.0, help="Multiplies the timed steps of every path.")
    parser.add_argument("--json", action="store_true", help="Print the rows as JSON.")
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    parser.add_argument("--data", help=argparse.SUPPRESS)
    parser.add_argument("--out", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        return worker_main(args)
    paths = [p.strip() for p in args.paths.split(",") if p.strip()]
    bad = [p for p in paths if p not in PRETRAIN_STEPS and p not in TRANSFER]
    if bad:
        parser.error(f"unknown path {bad[0]!r}; accepted: {', '.join(DEFAULT_PATHS)}")
    root = HERE.parent.parent
    rows = []
    with tempfile.TemporaryDirectory(prefix="tarp-heavy-") as tmp:
        work = Path(tmp)
        baseline, commit, data = _prepare(root, args.baseline, work)
        codes = {"this": root, "baseline": baseline}
        for path in paths:
            rounds = []
            for r in range(args.rounds):
                started = {which: _start_worker(codes[which], path, data, args.scale, work / f"{path}-{which}-{r}")
                           for which in (("this", "baseline") if r % 2 == 0 else ("baseline", "this"))}
                rounds.append({which: _result(proc, codes[which], path) for which, proc in started.items()})
            this, base = rounds[0]["this"], rounds[0]["baseline"]
            rows.append({"path": path, "unit": this["unit"],
                         "baseline": round(_median([r["baseline"]["rate"] for r in rounds]), 1),
                         "this": round(_median([r["this"]["rate"] for r in rounds]), 1),
                         "ratio": round(_median([r["this"]["rate"] / r["baseline"]["rate"] for r in rounds]), 3),
                         "ratios": [round(r["this"]["rate"] / r["baseline"]["rate"], 3) for r in rounds],
                         "outside_share_baseline": round(_median([r["baseline"]["outside_share"] for r in rounds]), 3),
                         "outside_share_this": round(_median([r["this"]["outside_share"] for r in rounds]), 3),
                         "rows": max(_row_difference(r["this"]["rows"], r["baseline"]["rows"]) for r in rounds)})
            if not args.json:
                row = rows[-1]
                print(f"{path:10s} {row['unit']:12s} {commit} {row['baseline']:8.1f}  this {row['this']:8.1f}  "
                      f"ratio {row['ratio']:.2f} (rounds {row['ratios']})  outside matmul/conv {row['outside_share_baseline']:.0%} -> "
                      f"{row['outside_share_this']:.0%}  rows {row['rows']:.1e}", flush=True)
    if args.json:
        print(json.dumps({"baseline": commit, "rounds": args.rounds, "scale": args.scale, "rows": rows}, indent=2))
        return
    print(f"\n| path | unit | {commit} | this | ratio (rounds) | outside matmul/conv, {commit} -> this | metric rows, "
          f"largest relative difference |\n|---|---|---:|---:|---:|---|---:|")
    for r in rows:
        print(f"| {r['path']} | {r['unit']} | {r['baseline']:.1f} | {r['this']:.1f} | {r['ratio']:.2f} "
              f"({', '.join(f'{x:.2f}' for x in r['ratios'])}) | "
              f"{r['outside_share_baseline']:.0%} -> {r['outside_share_this']:.0%} | {r['rows']:.1e} |")


if __name__ == "__main__":
    main()
