"""The study columns of `tarp report` (--at, --reference) and --table cost, on a real SQLite store
written through the Store API, with synthetic curves and run times whose numbers are worked out by
hand below."""

import json
import os
import subprocess
import sys
from datetime import datetime, timedelta, timezone
from pathlib import Path

import numpy as np
import pytest

from tarp_core.errors import BadInput
from tarp_core.report import build_aggregate_rows, format_csv, format_json, parse_steps, transfer_report
from tarp_core.report.cost import cost_rows, union_seconds
from tarp_core.report.stats import mean_ci, ratio_ci
from tarp_core.report.tables import table_cells
from tarp_core.store import Store

REPO = Path(__file__).resolve().parents[1]
EVAL_KEY = "eval/return"
GRID = list(range(0, 200_001, 25_000))  # evaluations every 25k env steps, to 200k

# Linear curves value = slope * step:
#   scratch: finals at 200k 50, 60, 70 (mean 60); at 100k 25, 30, 35 (mean 30)
#   tarp-bc: at 100k 130, 140, 150 (mean 140); its mean curve (140 per 100k) first reaches 60 at 50k (70)
#   vae: flat 20, never reaches 60
#   atc: 0.5 per 1k steps; seed 2 stops at 100k, so 150k is missing for it
SCRATCH = (50.0, 60.0, 70.0)
TARP_BC = (130.0, 140.0, 150.0)


def _log(run, steps, values):
    for step, value in zip(steps, values):
        run.log(step, {EVAL_KEY: float(value)})


def _transfer(store, method, seed, steps, values, config=None):
    with store.run(kind="transfer", method=method, suite="dmc", task="run", seed=seed,
                   config={"size": "small", **(config or {})}) as run:
        _log(run, steps, values)
    return run.id


# A clock the store reads instead of the real one, so run times are known: each run below starts and
# ends at chosen seconds after T0 (a day ago, so the run left running reads as abandoned).
T0 = datetime.now(timezone.utc).replace(microsecond=0) - timedelta(days=1)


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return T0 + timedelta(seconds=self.t)


@pytest.fixture(scope="module")
def store_url(tmp_path_factory):
    url = f"sqlite:///{tmp_path_factory.mktemp('study') / 'runs.db'}"
    clock = Clock()
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr("tarp_core.store.liveness.now", clock)
        store = Store(url)
        for seed, final in enumerate(SCRATCH):
            _transfer(store, "scratch", seed, GRID, [final * s / 200_000 for s in GRID])
        for seed, at_100k in enumerate(TARP_BC):
            _transfer(store, "tarp-bc", seed, GRID, [at_100k * s / 100_000 for s in GRID])
        for seed in range(3):
            _transfer(store, "vae", seed, GRID, [20.0] * len(GRID))
        for seed in range(3):
            steps = GRID if seed < 2 else GRID[:5]  # seed 2: to 100k only
            _transfer(store, "atc", seed, steps, [0.5 * s / 1000 for s in steps])
        _transfer(store, "oracle", 0, GRID, [300.0 * s / 200_000 for s in GRID])  # one seed

        # Timed runs for the cost table (wall seconds in brackets).
        clock.t = 10_000.0
        for wall in (100.0, 300.0, 200.0):  # pretrain tarp-bc, one after another, 20k steps each
            with store.run(kind="pretrain", method="tarp-bc", suite="dmc", seed=0, config={"steps": 20_000}) as run:
                run.log(20_000, {"loss": 0.1})
                clock.t += wall
        clock.t = 20_000.0
        seeds = [store.start_run(kind="transfer", method="tarp-bc", suite="dmc", task="walk", seed=s,
                                 config={"size": "small"}) for s in range(3)]
        for run in seeds:  # three seeds of one process, side by side for 1000 s
            _log(run, [0, 100_000], [0.0, 50.0])
        clock.t += 1000.0
        for run in seeds:
            run.finish()
        clock.t = 30_000.0
        with store.run(kind="collect", method="expert", suite="dmc", task="walk", seed=0, config={}) as run:
            for i in range(4):
                run.log(i, {"episode/steps": 500, "episode/return": 900.0})
            clock.t += 10.0  # 2000 env steps in 10 s
        with store.run(kind="probe", method="tarp-bc", suite="dmc", seed=0, config={"target": "state"}) as run:
            run.log(2000, {"probe/state_mse": 0.3})
            clock.t += 20.0  # 2000 steps in 20 s
        failed = store.start_run(kind="pretrain", method="tarp-bc", suite="dmc", seed=1, config={"steps": 20_000})
        clock.t += 50.0
        failed.finish("failed", "RuntimeError: boom")
        store.start_run(kind="pretrain", method="vae", suite="dmc", seed=0, config={})  # never ends
        store.close()
    return url


@pytest.fixture(scope="module")
def report(store_url):
    store = Store(store_url)
    yield transfer_report(store, suite="dmc", task="run", at_steps=[100_000, 110_000, 150_000, 250_000],
                          reference="scratch")
    store.close()


def _rows(report):
    return {r.method: r for r in report.rows}


def _at(row, step):
    return next(a for a in row.at if a.step == step)


# ---- --at ---------------------------------------------------------------------------------------

def test_parse_steps():
    assert parse_steps("200000, 100000,100k,1e5") == [100_000, 200_000]
    assert parse_steps(None) == [] and parse_steps(" ") == []
    for bad in ("abc", "-5", "1.5", "100,x", "inf"):
        with pytest.raises(BadInput, match="bad env step"):
            parse_steps(bad)


def test_value_at_a_step_is_the_mean_over_seeds_with_its_interval(report):
    rows = _rows(report)
    tarp = _at(rows["tarp-bc"], 100_000)
    assert (tarp.seeds, tarp.seeds_total) == (3, 3)
    assert tarp.mean == pytest.approx(140.0)
    want = mean_ci(np.array(TARP_BC))  # 140 +- t(2) * 10 / sqrt(3) = [115.2, 164.8]
    assert (tarp.ci_lo, tarp.ci_hi) == (pytest.approx(want.lo), pytest.approx(want.hi))
    assert tarp.ci_lo == pytest.approx(115.16, abs=0.01) and tarp.ci_hi == pytest.approx(164.84, abs=0.01)
    assert _at(rows["scratch"], 100_000).mean == pytest.approx(30.0)
    # 110k's window, [99k, 121k], holds one evaluation of each seed, 100k's: its value, not one interpolated
    assert _at(rows["tarp-bc"], 110_000).mean == pytest.approx(140.0)


def test_a_step_reads_the_mean_of_the_evaluations_within_10_percent_of_it(tmp_path):
    store = Store(f"sqlite:///{tmp_path / 'runs.db'}")
    steps = list(range(0, 220_001, 10_000))
    for seed, offset in enumerate((0.0, 6.0)):
        # a zigzag: 60 at even tens of thousands, 40 at odd, so one evaluation is no read-out
        _transfer(store, "atc", seed, steps, [offset + (60.0 if (s // 10_000) % 2 == 0 else 40.0) for s in steps])
    _transfer(store, "atc", 2, [0, 50_000, 150_000], [0.0, 10.0, 99.0])  # nothing within 100k +- 10k
    rows = {r.method: r for r in transfer_report(store, task="run", at_steps=[100_000, 200_000, 0]).rows}
    at_100k, at_200k, at_0 = (_at(rows["atc"], s) for s in (100_000, 200_000, 0))
    # 100k: 90k, 100k, 110k -> (40 + 60 + 40) / 3; 200k: 180k..220k -> (60 + 40 + 60 + 40 + 60) / 5
    assert (at_100k.seeds, at_100k.seeds_total) == (2, 3)
    assert at_100k.mean == pytest.approx((140.0 / 3 + 140.0 / 3 + 6.0) / 2)
    assert at_200k.mean == pytest.approx(52.0 + 3.0) and at_200k.seeds == 2
    assert at_0.seeds == 3 and at_0.mean == pytest.approx((60.0 + 66.0 + 0.0) / 3)  # a window of one step
    store.close()


def test_a_step_past_a_runs_last_evaluation_is_missing_for_that_run(report):
    atc = _rows(report)["atc"]
    at_100k, at_150k, at_250k = (_at(atc, s) for s in (100_000, 150_000, 250_000))
    assert (at_100k.seeds, at_100k.mean) == (3, pytest.approx(50.0))
    assert (at_150k.seeds, at_150k.seeds_total) == (2, 3)  # seed 2 stopped at 100k: not extrapolated
    assert at_150k.mean == pytest.approx(75.0)
    assert at_250k.seeds == 0 and at_250k.mean is None and at_250k.ratio is None
    assert all(_at(r, 250_000).mean is None for r in report.rows)  # nobody ran to 250k


# ---- --reference --------------------------------------------------------------------------------

def test_ratio_to_the_reference_and_its_interval(report):
    rows = _rows(report)
    tarp = _at(rows["tarp-bc"], 100_000)
    true = 140.0 / 30.0
    assert tarp.ratio == pytest.approx(true)
    assert tarp.ratio_ci_lo < true < tarp.ratio_ci_hi
    want = ratio_ci(np.array(TARP_BC), np.array(SCRATCH) / 2)  # scratch at 100k: half its final
    assert (tarp.ratio_ci_lo, tarp.ratio_ci_hi) == (pytest.approx(want.lo), pytest.approx(want.hi))
    # the t interval on the log-ratio reaches past the seeds' extreme ratios (130 / 35, 150 / 25)
    assert tarp.ratio_ci_lo < 130.0 / 35.0 and tarp.ratio_ci_hi > 150.0 / 25.0
    assert tarp.ratio >= 2.0  # "is TARP-BC's return at 100k at least twice scratch's": yes
    assert _at(rows["vae"], 100_000).ratio == pytest.approx(20.0 / 30.0)
    assert _at(rows["scratch"], 100_000).ratio == 1.0 and _at(rows["scratch"], 100_000).ratio_ci_lo is None
    oracle = _at(rows["oracle"], 100_000)  # one seed: a ratio, no interval
    assert oracle.ratio == pytest.approx(150.0 / 30.0) and oracle.ratio_ci_lo is None


def test_a_ratio_above_a_floor_is_the_ratio_of_the_gains_above_it(store_url):
    # Returns that go below 0 (Doom's random policy scores -2.25) have no ratio of means; the ratio of the
    # gains above a floor has one. Here the floor -40 puts every mean above it.
    store = Store(store_url)
    try:
        floored = transfer_report(store, suite="dmc", task="run", at_steps=[100_000], reference="scratch",
                                  ratio_above=-40.0)
    finally:
        store.close()
    tarp = _at(_rows(floored)["tarp-bc"], 100_000)
    assert tarp.ratio == pytest.approx((140.0 + 40.0) / (30.0 + 40.0))
    want = ratio_ci(np.array(TARP_BC) + 40.0, np.array(SCRATCH) / 2 + 40.0)
    assert (tarp.ratio_ci_lo, tarp.ratio_ci_hi) == (pytest.approx(want.lo), pytest.approx(want.hi))
    assert tarp.mean == pytest.approx(140.0)  # the returns themselves are as logged
    assert _at(_rows(floored)["scratch"], 100_000).ratio == 1.0
    titles, _ = table_cells(floored.rows)
    assert "return above -40 @ 100,000 / scratch's [95% CI]" in titles
    assert json.loads(format_json(floored.rows))["rows"][0]["ratio_above"] == -40.0


def test_ratio_ci_on_plain_arrays():
    rng = np.random.default_rng(0)
    num, den = rng.normal(200.0, 10.0, size=20), rng.normal(100.0, 5.0, size=20)
    ratio, lo, hi = ratio_ci(num, den)
    assert ratio == pytest.approx(num.mean() / den.mean())
    assert lo < 2.0 < hi and hi - lo < 0.3  # contains the true ratio, and is narrow for 20 seeds
    assert all(np.isnan(ratio_ci(num, [0.0, 0.0])))  # a ratio to nothing means nothing
    assert np.isnan(ratio_ci(num, [5.0]).lo)  # one seed of the reference: its spread is unknown


def test_steps_to_reach_the_references_final_return(report):
    rows = _rows(report)
    assert rows["tarp-bc"].reference_final_return == pytest.approx(60.0)
    assert rows["tarp-bc"].reference_final_step == 200_000
    assert (rows["tarp-bc"].steps_to_reference, rows["tarp-bc"].reached_reference) == (50_000, True)
    assert (rows["scratch"].steps_to_reference, rows["scratch"].reached_reference) == (200_000, True)
    assert (rows["vae"].steps_to_reference, rows["vae"].reached_reference) == (None, False)
    # atc's mean curve is on the span all its seeds cover (to 100k): 50 there, short of 60
    assert rows["atc"].reached_reference is False


def test_study_columns_in_the_text_table_json_and_csv(report):
    titles, body = table_cells(report.rows)
    assert "return @ 100,000 (mean [95% CI], seeds reached)" in titles
    assert "return @ 100,000 / scratch's [95% CI]" in titles and "env steps to scratch's final return" in titles
    cells = {row[2]: dict(zip(titles, row)) for row in body}
    assert cells["tarp-bc"]["return @ 100,000 (mean [95% CI], seeds reached)"].startswith("140.0 [")
    assert cells["tarp-bc"]["return @ 100,000 (mean [95% CI], seeds reached)"].endswith("(3/3)")
    assert cells["atc"]["return @ 150,000 (mean [95% CI], seeds reached)"].endswith("(2/3)")
    assert cells["tarp-bc"]["return @ 100,000 / scratch's [95% CI]"].startswith("4.67 [")
    assert cells["tarp-bc"]["env steps to scratch's final return"] == "50,000"
    assert cells["vae"]["env steps to scratch's final return"] == "not reached by 200,000"
    assert cells["atc"]["env steps to scratch's final return"] == "not reached by 100,000"  # its common span
    doc = json.loads(format_json(report.rows))
    tarp = next(r for r in doc["rows"] if r["method"] == "tarp-bc")
    assert tarp["return_at_100000_mean"] == pytest.approx(140.0) and tarp["return_at_100000_seeds"] == 3
    assert tarp["ratio_at_100000"] == pytest.approx(140 / 30) and tarp["steps_to_reference"] == 50_000
    assert tarp["reference_method"] == "scratch" and tarp["return_at_250000_mean"] is None
    assert "ratio_at_100000_ci_lo" in format_csv(report.rows).splitlines()[0]


def test_unknown_reference_is_bad_input(store_url):
    with pytest.raises(BadInput, match="--reference 'nosuchmethod' is not a method.*scratch"):
        transfer_report(Store(store_url), suite="dmc", task="run", reference="nosuchmethod")


def test_aggregate_steps_to_the_references_final_score(report):
    rows = {r.method: r for r in build_aggregate_rows(report.groups, reference="scratch")}
    # the scores are divided by one number per task, so the steps match the transfer table's
    assert rows["tarp-bc"].reference_final == pytest.approx(60.0 / 300.0)  # best run: the oracle's 300
    assert (rows["tarp-bc"].steps_to_reference, rows["tarp-bc"].reached_reference) == (50_000, True)
    assert rows["vae"].reached_reference is False and rows["vae"].steps_to_reference is None
    with pytest.raises(BadInput, match="nosuchmethod"):
        build_aggregate_rows(report.groups, reference="nosuchmethod")


# ---- --table cost -------------------------------------------------------------------------------

def test_union_seconds():
    t = lambda s: T0 + timedelta(seconds=s)  # noqa: E731
    assert union_seconds([(t(0), t(10)), (t(5), t(20)), (t(30), t(31))]) == pytest.approx(21.0)


def test_cost_rows(store_url):
    rows = {(r.kind, r.method, r.size): r for r in cost_rows(Store(store_url), suite="dmc")}
    pre = rows[("pretrain", "tarp-bc", None)]
    assert pre.runs == 3 and pre.wall_median_s == pytest.approx(200.0) and pre.wall_total_s == pytest.approx(600.0)
    assert pre.processes == 1 and pre.process_wall_s == pytest.approx(600.0)  # one after another
    assert pre.step_unit == "steps" and pre.steps_median == 20_000
    assert pre.throughput_median == pytest.approx(100.0)  # 20000/100, /300, /200 -> median 100
    assert pre.throughput_per_process == pytest.approx(60_000 / 600.0)
    assert pre.left_out == {"failed": 1}
    walk = rows[("transfer", "tarp-bc", "small")]
    # the fixture's curve runs are timed too (0 s each, all at the same instant) and share the row
    assert walk.runs == 3 + 3
    assert walk.wall_total_s == pytest.approx(3000.0) and walk.process_wall_s == pytest.approx(1000.0)
    assert walk.step_unit == "env steps"
    collect = rows[("collect", "expert", None)]
    assert collect.throughput_median == pytest.approx(200.0) and collect.step_unit == "agent steps"
    assert rows[("probe (state)", "tarp-bc", None)].throughput_median == pytest.approx(100.0)
    vae = rows[("pretrain", "vae", None)]
    assert vae.runs == 0 and vae.wall_median_s is None and vae.left_out == {"abandoned": 1}
    kinds = [k for k, _, _ in rows]
    assert kinds.index("collect") < kinds.index("pretrain") < kinds.index("transfer") < kinds.index("probe (state)")


def test_cost_rows_leave_out_the_time_a_resumed_run_lay_stopped(tmp_path, monkeypatch):
    # Two seeds of one process work 300 s (a log every 30 s), are interrupted, lie stopped for two
    # hours, and are resumed for 300 s more: 600 s of work each, 600 s of the process's time.
    clock = Clock()
    monkeypatch.setattr("tarp_core.store.liveness.now", clock)
    store = Store(f"sqlite:///{tmp_path / 'runs.db'}")
    seeds = [store.start_run(kind="transfer", method="vae", suite="dmc", task="run", seed=s, config={"size": "small"})
             for s in range(2)]

    def work(runs, first_step):
        for i in range(11):
            for run in runs:
                run.log(first_step + 1000 * i, {"sac/critic_loss": 1.0})
            clock.t += 30.0 if i < 10 else 0.0

    work(seeds, 0)
    for run in seeds:
        run.finish("interrupted")
    clock.t += 7200.0
    resumed = [store.resume_run(run.id) for run in seeds]
    work(resumed, 10_000)
    for run in resumed:
        run.finish()
    (row,) = cost_rows(store)
    assert store.get_run(seeds[0].id).duration_s == pytest.approx(7800.0)  # end minus first start
    assert row.wall_median_s == pytest.approx(600.0) and row.process_wall_s == pytest.approx(600.0)
    assert row.throughput_median == pytest.approx(20_000 / 600.0)
    store.close()


def test_cost_rows_name_a_checkpoint_policy_by_its_file(tmp_path):
    store = Store(f"sqlite:///{tmp_path / 'runs.db'}")
    for policy, task in (("checkpoint:/a/deep/folder/dmc-stand.pt", "stand"), ("random", "stand")):
        with store.run(kind="collect", method=policy, suite="dmc", task=task, seed=0, config={}) as run:
            run.log(0, {"episode/steps": 500, "episode/return": 1.0})
    assert sorted(r.method for r in cost_rows(store)) == ["checkpoint-dmc-stand", "random"]
    store.close()


def test_cost_rows_filters(store_url):
    store = Store(store_url)
    with_failed = {(r.kind, r.method): r for r in cost_rows(store, include_incomplete=True)}
    assert with_failed[("pretrain", "tarp-bc")].runs == 4 and with_failed[("pretrain", "tarp-bc")].left_out == {}
    on_walk = cost_rows(store, task="walk")  # pretraining and probes serve every task: kept
    assert {r.kind for r in on_walk} == {"collect", "pretrain", "transfer", "probe (state)"}
    assert {r.runs for r in on_walk if r.kind == "transfer"} == {3}
    with pytest.raises(BadInput, match="no runs match suite=metaworld"):
        cost_rows(store, suite="metaworld")


# ---- the command line ---------------------------------------------------------------------------

def _tarp(*args, cwd):
    env = {**os.environ, "MUJOCO_GL": "egl", "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "tarp_cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=120)


def test_cli_transfer_at_and_reference_json_and_table(store_url, tmp_path):
    done = _tarp("--db", store_url, "report", "--task", "run", "--at", "100k,200000", "--reference", "scratch",
                 "--json", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    doc = json.loads(done.stdout)
    assert doc["filters"]["at"] == [100_000, 200_000] and doc["filters"]["reference"] == "scratch"
    assert doc["filters"]["at_window_percent"] == 10
    tarp = next(r for r in doc["rows"] if r["method"] == "tarp-bc")
    assert tarp["return_at_200000_mean"] == pytest.approx(280.0) and tarp["ratio_at_200000"] == pytest.approx(280 / 60)
    text = _tarp("--db", store_url, "report", "--task", "run", "--at", "100000", "--reference", "scratch",
                 cwd=tmp_path)
    assert text.returncode == 0, text.stderr
    assert "not reached" in text.stdout and "(3/3)" in text.stdout
    assert "scratch's final return (mean over seeds at its last common step): dmc/run 60.0 at 200,000" in text.stdout
    assert ("--at columns: each seed's window mean of evaluations within ±10% of each step (100,000: "
            "90,000-110,000), then the mean over those seeds with a 95% Student-t interval, ratios a t "
            "interval on the log-ratio") in text.stdout
    floored = _tarp("--db", store_url, "report", "--task", "run", "--at", "100k", "--reference", "scratch",
                    "--ratio-above", "-40", "--json", cwd=tmp_path)
    assert floored.returncode == 0, floored.stderr
    doc = json.loads(floored.stdout)
    tarp = next(r for r in doc["rows"] if r["method"] == "tarp-bc")
    assert doc["filters"]["ratio_above"] == -40.0 and tarp["ratio_at_100000"] == pytest.approx(180 / 70)


def test_cli_aggregate_reference_and_html(store_url, tmp_path):
    done = _tarp("--db", store_url, "report", "--table", "aggregate", "--task", "run", "--reference", "scratch",
                 "--json", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    rows = {r["method"]: r for r in json.loads(done.stdout)["rows"]}
    assert rows["tarp-bc"]["steps_to_reference"] == 50_000 and rows["vae"]["reached_reference"] is False
    page = _tarp("--db", store_url, "report", "--task", "run", "--at", "100000", "--reference", "scratch",
                 "--html", str(tmp_path / "page"), cwd=tmp_path)
    assert page.returncode == 0, page.stderr
    html = (tmp_path / "page" / "index.html").read_text()
    assert "return @ 100,000 / scratch&#x27;s [95% CI]" in html and "not reached" in html
    assert "window mean of evaluations within ±10% of each step" in html
    assert "env steps to scratch&#x27;s final score" in html  # the aggregate table's column


def test_cli_cost_json_and_table(store_url, tmp_path):
    done = _tarp("--db", store_url, "report", "--table", "cost", "--json", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    doc = json.loads(done.stdout)
    pre = next(r for r in doc["rows"] if (r["kind"], r["method"]) == ("pretrain", "tarp-bc"))
    assert pre["wall_median_s"] == pytest.approx(200.0) and pre["left_out"] == {"failed": 1}
    text = _tarp("--db", store_url, "report", "--table", "cost", cwd=tmp_path)
    assert text.returncode == 0, text.stderr
    cells = next([c.strip() for c in line.split("│")[1:-1]] for line in text.stdout.splitlines()
                 if "pretrain" in line and "tarp-bc" in line)
    # runs, median wall, total wall, processes, process wall, unit, median steps, steps/s (median run, per process)
    assert cells[3:12] == ["3", "3.3 min", "10.0 min", "1", "10.0 min", "steps", "20,000", "100", "100"]
    assert "left out: 2 runs" in text.stdout


@pytest.mark.parametrize("args, message", [
    (("--reference", "nosuchmethod"), "error: --reference 'nosuchmethod' is not a method of the reported runs"),
    (("--at", "abc"), "error: bad env step 'abc' in --at 'abc'"),
    (("--at=-100000",), "error: bad env step '-100000' in --at '-100000'"),
    (("--table", "aggregate", "--at", "100000"), "error: --at adds columns to --table transfer"),
    (("--table", "cost", "--reference", "scratch"), "error: --table cost takes no --plot, --html, --at or --reference"),
    (("--at", "100000", "--ratio-above", "-2"), "error: --ratio-above sets the floor of --table transfer's ratios"),
    (("--at", "100000", "--reference", "scratch", "--ratio-above", "nan"), "error: --ratio-above must be a finite"),
])
def test_cli_bad_input_is_one_line_and_exit_2(store_url, tmp_path, args, message):
    done = _tarp("--db", store_url, "report", *args, cwd=tmp_path)
    assert done.returncode == 2
    assert done.stderr.strip().startswith(message) and len(done.stderr.strip().splitlines()) == 1
    assert done.stdout == ""


def test_one_evaluations_spread_is_the_mean_logged_sd_in_each_window(tmp_path):
    """Runs that log eval/return_std (every transfer since issue 38) get an sd column per --at step: the mean
    over the window's evaluations of every seed; runs that log none get none."""
    store = Store(f"sqlite:///{tmp_path / 'runs.db'}")
    steps = [0, 90_000, 100_000, 110_000, 200_000]
    for seed, sds in enumerate(([9.0, 1.0, 2.0, 3.0, 4.0], [9.0, 5.0, 6.0, 7.0, 8.0])):
        with store.run(kind="transfer", method="scratch", suite="doom", task="balanced", seed=seed,
                       config={"size": "small"}) as run:
            for step, sd in zip(steps, sds):
                run.log(step, {EVAL_KEY: 1.0 + seed, "eval/return_std": sd})
    _transfer(store, "oracle", 0, steps, [2.0] * 5)  # a run from before eval/return_std
    report = transfer_report(store, at_steps=[100_000, 200_000])
    rows = _rows(report)
    assert _at(rows["scratch"], 100_000).spread == pytest.approx((1 + 2 + 3 + 5 + 6 + 7) / 6)
    assert _at(rows["scratch"], 200_000).spread == pytest.approx(6.0)
    assert _at(rows["oracle"], 100_000).spread is None
    titles, body = table_cells(report.rows)
    cells = {row[2]: dict(zip(titles, row)) for row in body}
    assert cells["scratch"]["one evaluation's sd @ 100,000"] == "4.0"
    assert cells["oracle"]["one evaluation's sd @ 200,000"] == "-"
    doc = {r["method"]: r for r in json.loads(format_json(report.rows))["rows"]}
    assert doc["scratch"]["eval_sd_at_200000"] == pytest.approx(6.0) and doc["oracle"]["eval_sd_at_200000"] is None
    store.close()
