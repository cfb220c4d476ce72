"""`tarp report`: t intervals, normalised AUC, curve alignment, tables, PNGs and the CLI, on a real
SQLite store filled with transfer runs whose numbers are worked out by hand below."""

import csv
import io
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from scipy.stats import t as t_dist

from tarp_core.errors import BadInput
from tarp_core.report import (EVAL_KEY, format_csv, format_json, format_markdown, parse_run_ids,
                              plot_path, run_label, transfer_report, write_transfer_plots)
from tarp_core.report.curves import SeedCurve, align, clean_series
from tarp_core.report.style import DEFAULT_SIZE_PX, KNOWN_COLOURS, assign_colours, legend_order
from tarp_core.report.stats import mean_ci, normalised_auc

REPO = Path(__file__).resolve().parents[1]
PYTHON = sys.executable


# ---- statistics on plain arrays -----------------------------------------------------------------

def test_mean_ci_is_the_student_t_interval_and_narrows_with_more_seeds():
    rng = np.random.default_rng(123)
    few, many = rng.normal(500, 80, size=3), rng.normal(500, 80, size=30)
    for samples in (few, many):
        mean, lo, hi = mean_ci(samples)
        half = t_dist.ppf(0.975, samples.size - 1) * samples.std(ddof=1) / np.sqrt(samples.size)
        assert mean == pytest.approx(samples.mean())
        assert (lo, hi) == (pytest.approx(mean - half), pytest.approx(mean + half))
    width_few = np.subtract(*mean_ci(few)[2:0:-1])
    width_many = np.subtract(*mean_ci(many)[2:0:-1])
    assert width_many < 0.7 * width_few


def test_normalised_auc_of_known_curves():
    # piecewise linear: area 1 (0..1) + 4 (1..3) = 5 over a span of 3
    assert normalised_auc([0, 1, 3], [0, 2, 2]) == pytest.approx(5 / 3)
    # a constant curve's mean return is the constant, whatever the step spacing
    assert normalised_auc([100, 150, 1000], [7, 7, 7]) == pytest.approx(7)
    # x^2 on [0, 1] sampled densely -> 1/3
    x = np.linspace(0, 1, 2001)
    assert normalised_auc(x * 50_000, x ** 2) == pytest.approx(1 / 3, abs=1e-6)
    assert normalised_auc([10], [42.0]) == 42.0
    with pytest.raises(ValueError):
        normalised_auc([0, 1], [1.0])


def test_align_interpolates_onto_union_within_common_span():
    a = SeedCurve(1, 0, np.array([0.0, 1000, 2000, 3000]), np.array([0.0, 10, 20, 30]))
    b = SeedCurve(2, 1, np.array([500.0, 1500, 2500, 3500]), np.array([5.0, 15, 25, 35]))
    aligned = align([a, b])
    np.testing.assert_array_equal(aligned.grid, [500, 1000, 1500, 2000, 2500, 3000])
    np.testing.assert_allclose(aligned.values[0], [5, 10, 15, 20, 25, 30])
    np.testing.assert_allclose(aligned.values[1], [5, 10, 15, 20, 25, 30])
    disjoint = SeedCurve(3, 2, np.array([4000.0, 5000]), np.array([1.0, 2.0]))
    assert align([a, disjoint]).grid.size == 0


def test_clean_series_sorts_and_keeps_last_value_of_a_repeated_step():
    steps, values = clean_series([2000, 0, 1000, 1000], [3.0, 1.0, 2.0, 2.5])
    np.testing.assert_array_equal(steps, [0, 1000, 2000])
    np.testing.assert_array_equal(values, [1.0, 2.5, 3.0])


def test_labels_colours_and_legend_order():
    assert run_label("tarp-bc", {"finetune": True}) == "tarp-bc (finetuned)"
    assert run_label("atc", {"finetune": False}) == "atc"
    labels = ["scratch", "atc", "tarp-bc (finetuned)", "oracle", "tarp-bc", "tarp-new", "my-method"]
    colours = assign_colours(labels)
    assert colours["tarp-bc"] == colours["tarp-bc (finetuned)"] == KNOWN_COLOURS["tarp-bc"]
    assert len({colours[l] for l in labels if l != "tarp-bc (finetuned)"}) == 6
    blue = colours["tarp-new"].lstrip("#")
    r, g, b = (int(blue[i:i + 2], 16) for i in (0, 2, 4))
    assert b > r and b > g  # an unknown task-induced method still gets a blue
    assert legend_order(labels) == ["tarp-bc", "tarp-bc (finetuned)", "tarp-new", "atc", "oracle",
                                    "scratch", "my-method"]


def test_parse_run_ids():
    assert parse_run_ids("1, 2,3") == [1, 2, 3]
    assert parse_run_ids(None) is None and parse_run_ids(" ") is None
    with pytest.raises(BadInput, match="'x'"):
        parse_run_ids("1,x")


# ---- a real store with hand-computable transfer runs ------------------------------------------------

STEPS = [0, 1000, 2000, 3000, 4000]
ATC_SHAPE = np.array([0.0, 100.0, 150.0, 175.0, 200.0])  # concave, so the trapezoid is not trivial


def _curve(method, seed):
    """(steps, returns) of the fake runs; expected numbers are in EXPECTED."""
    if method == "tarp-bc":  # linear: 10 + slope * k
        slope = (100, 110, 120)[seed]
        return STEPS, [10.0 + slope * k for k in range(5)]
    if method == "atc":
        return STEPS, list(ATC_SHAPE * (0.8, 1.0, 1.2)[seed])
    if method == "scratch":  # linear; seed 2 evaluated on another grid, beyond 4000
        slope = (20, 30, 40)[seed] / 1000
        steps = [0, 1500, 3000, 4500] if seed == 2 else STEPS
        return steps, [5.0 + slope * s for s in steps]
    raise AssertionError(method)


# return at 4000 and AUC/span per seed, by hand:
#   tarp-bc: finals 410, 450, 490; linear AUC/span = (10 + final) / 2 = 210, 230, 250
#   atc: trapezoid of ATC_SHAPE = (50 + 125 + 162.5 + 187.5) * 1000 / 4000 = 131.25 -> x 0.8, 1, 1.2;
#        finals 160, 200, 240
#   scratch: common span 0..4000; finals 85, 125, 165; AUC/span = (5 + final) / 2 = 45, 65, 85
EXPECTED = {
    "tarp-bc": dict(finals=[410, 450, 490], aucs=[210, 230, 250]),
    "atc": dict(finals=[160, 200, 240], aucs=[105, 131.25, 157.5]),
    "scratch": dict(finals=[85, 125, 165], aucs=[45, 65, 85]),
}


def _log_curve(run, steps, values):
    for step, value in zip(steps, values):
        run.log(step, {EVAL_KEY: value, "train/loss": 1.0})


@pytest.fixture(scope="module")
def store_url(tmp_path_factory):
    from tarp_core.store import Store

    path = tmp_path_factory.mktemp("report") / "runs.db"
    url = f"sqlite:///{path}"
    store = Store(url)
    with store.run(kind="pretrain", method="tarp-bc", suite="dmc", seed=0, config={}) as pre:
        pre.log(0, {"loss": 1.0})
    for method in ("tarp-bc", "atc", "scratch"):
        for seed in range(3):
            config = {"finetune": False, "size": "small", "encoder_run": pre.id if method == "tarp-bc" else None}
            with store.run(kind="transfer", method=method, suite="dmc", task="run", seed=seed, config=config,
                           parent_id=pre.id if method == "tarp-bc" else None) as run:
                _log_curve(run, *_curve(method, seed))
    # a finetuned variant with one seed: its own curve, no band
    with store.run(kind="transfer", method="tarp-bc", suite="dmc", task="run", seed=0,
                   config={"finetune": True, "size": "small"}, parent_id=pre.id) as run:
        _log_curve(run, STEPS, [10.0, 200.0, 350.0, 450.0, 500.0])
    # an atc run still going (covers 0..2000 only) and a scratch run that failed
    running = store.start_run(kind="transfer", method="atc", suite="dmc", task="run", seed=3,
                              config={"finetune": False})
    _log_curve(running, [0, 1000, 2000], [0.0, 100.0, 150.0])
    running.flush()
    failed = store.start_run(kind="transfer", method="scratch", suite="dmc", task="run", seed=3, config={})
    _log_curve(failed, [0, 1000], [5.0, 25.0])
    failed.finish("failed", "RuntimeError: boom")
    # another task, for --out file checks
    with store.run(kind="transfer", method="tarp-bc", suite="dmc", task="walk", seed=0, config={}) as run:
        _log_curve(run, STEPS, [1.0, 2.0, 3.0, 4.0, 5.0])
    store.close()
    return url


@pytest.fixture(scope="module")
def store(store_url):
    from tarp_core.store import Store

    s = Store(store_url)
    yield s
    s.close()


def test_report_rows_match_hand_computed_numbers(store):
    report = transfer_report(store, suite="dmc", task="run")
    rows = {r.method: r for r in report.rows}
    assert list(rows) == ["tarp-bc", "tarp-bc (finetuned)", "atc", "scratch"]  # the paper's grouping
    assert all(isinstance(r.last_step, int) for r in report.rows)
    for method, want in EXPECTED.items():
        row = rows[method]
        assert row.seeds == 3 and len(row.run_ids) == 3
        assert (row.first_step, row.last_step) == (0, 4000)
        assert row.return_last_mean == pytest.approx(np.mean(want["finals"]))
        assert row.auc_mean_return == pytest.approx(np.mean(want["aucs"]))
        # 95% Student-t intervals over the 3 seeds (sd 40 of the finals: +- 4.303 * 40 / sqrt(3) for tarp-bc)
        for values, lo, hi in ((want["finals"], row.return_last_ci_lo, row.return_last_ci_hi),
                               (want["aucs"], row.auc_mean_return_ci_lo, row.auc_mean_return_ci_hi)):
            half = t_dist.ppf(0.975, 2) * np.std(values, ddof=1) / np.sqrt(3)
            assert (lo, hi) == (pytest.approx(np.mean(values) - half), pytest.approx(np.mean(values) + half))
    assert rows["tarp-bc"].left_out == {}
    assert rows["atc"].left_out == {"running": 1}
    assert rows["scratch"].left_out == {"failed": 1}
    fine = rows["tarp-bc (finetuned)"]
    assert fine.seeds == 1 and fine.return_last_mean == 500.0 and fine.return_last_ci_lo is None
    assert fine.auc_mean_return == pytest.approx((105 + 275 + 400 + 475) * 1000 / 4000)
    assert report.statuses == {"completed": 10, "running": 1, "failed": 1}


def test_include_incomplete_uses_running_runs_on_their_common_span(store):
    report = transfer_report(store, suite="dmc", task="run", include_incomplete=True)
    atc = next(r for r in report.rows if r.method == "atc")
    assert atc.seeds == 4 and atc.left_out == {} and atc.last_step == 2000
    # at 2000: 150 * (0.8, 1, 1.2) and the running run's 150
    assert atc.return_last_mean == pytest.approx(150.0 * (0.8 + 1.0 + 1.2 + 1.0) / 4)


def test_run_id_and_status_filters(store):
    scratch_ids = [r.id for r in store.list_runs(kind="transfer", method="scratch", status="completed")]
    report = transfer_report(store, run_ids=scratch_ids[:2])
    assert [(r.method, r.seeds) for r in report.rows] == [("scratch", 2)]
    with pytest.raises(BadInput, match="no transfer runs match kind=transfer suite=metaworld"):
        transfer_report(store, suite="metaworld")
    with pytest.raises(BadInput, match="no transfer run with id 9999"):
        transfer_report(store, run_ids=[9999])
    running = [r.id for r in store.list_runs(kind="transfer", status="running")]
    with pytest.raises(BadInput, match="1 running.*--include-incomplete"):
        transfer_report(store, run_ids=running)


def test_formats(store):
    rows = transfer_report(store, suite="dmc", task="run").rows
    text = format_csv(rows)
    assert text.startswith("suite,task,method,seeds,first_step,last_step,return_last_mean")
    atc = next(r for r in csv.DictReader(io.StringIO(text)) if r["method"] == "atc")
    assert float(atc["return_last_mean"]) == pytest.approx(200)
    assert float(atc["auc_mean_return"]) == pytest.approx(131.25)
    assert atc["left_out"] == "running=1" and len(atc["run_ids"].split()) == 3
    doc = json.loads(format_json(rows, plots=[]))
    by_method = {r["method"]: r for r in doc["rows"]}
    assert by_method["tarp-bc"]["return_last_mean"] == pytest.approx(450)
    assert by_method["tarp-bc (finetuned)"]["return_last_ci_lo"] is None
    md = format_markdown(rows).splitlines()
    assert md[0].startswith("| suite | task | method | seeds | return @ last step")
    assert "AUC / step span = mean return" in md[0] and "runs left out" in md[0]
    assert set(md[1]) <= set("|-:") and len(md) == 2 + len(rows)
    assert any("| atc | 3 | 200.0 [" in line and "| 1 running |" in line for line in md)


def _assert_curve_png(path):
    img = Image.open(path)
    img.verify()  # a well-formed PNG
    img = Image.open(path).convert("RGB")
    assert img.size == DEFAULT_SIZE_PX
    pixels = np.asarray(img, dtype=np.float64)
    assert pixels.std() > 10  # not blank
    # the tarp-bc curve is drawn in the paper's sapphire
    sapphire = np.array([0x0F, 0x52, 0xBA])
    assert (np.abs(pixels - sapphire).max(axis=2) < 12).sum() > 200


def test_plots_are_written_per_suite_and_task(store, tmp_path):
    report = transfer_report(store, suite="dmc")
    paths = write_transfer_plots(report, out=tmp_path / "figs")
    assert sorted(p.name for p in paths) == ["transfer-dmc-run.png", "transfer-dmc-walk.png"]
    for p in paths:
        _assert_curve_png(p)
    assert not list((tmp_path / "figs").glob("*.partial"))
    with pytest.raises(BadInput, match="2 \\(suite, task\\) pairs"):
        write_transfer_plots(report, out=tmp_path / "one.png")
    assert plot_path(None, "dmc", "run") == Path("reports/transfer-dmc-run.png")
    assert plot_path(tmp_path / "x.png", "dmc", "run") == tmp_path / "x.png"


# ---- the command line ---------------------------------------------------------------------------

def _tarp(*args, cwd):
    env = {**os.environ, "MUJOCO_GL": "egl", "PYTHONPATH": str(REPO)}
    return subprocess.run([PYTHON, "-m", "tarp_cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=120)


def test_cli_plot_and_json(store_url, tmp_path):
    out = tmp_path / "fig.png"
    done = _tarp("--db", store_url, "report", "--plot", "transfer", "--suite", "dmc", "--task", "run",
                 "--out", str(out), "--format", "json", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    doc = json.loads(done.stdout)
    assert doc["plots"] == [str(out)]
    assert doc["status_counts"] == {"completed": 9 + 1, "running": 1, "failed": 1}
    assert {r["method"] for r in doc["rows"]} == {"tarp-bc", "tarp-bc (finetuned)", "atc", "scratch"}
    _assert_curve_png(out)


def test_cli_recipe_filter_takes_the_recipe_file_a_user_ran(tmp_path):
    """`tarp experiment run docs/studies/x.toml` tags its runs recipe=x; `report --recipe` takes either."""
    from tarp_core.store import Store

    url = f"sqlite:///{tmp_path / 'runs.db'}"
    store = Store(url)
    for seed, final in enumerate((30.0, 50.0)):
        with store.run(kind="transfer", method="atc", suite="dmc", task="run", seed=seed, config={}) as run:
            run.log(0, {EVAL_KEY: 0.0})
            run.log(1000, {EVAL_KEY: final})
        store.tag_run(run.id, {"recipe": "comparison-x"} if seed == 0 else {"recipe": "other"})
    by_name = _tarp("--db", url, "report", "--recipe", "comparison-x", "--format", "json", cwd=tmp_path)
    by_file = _tarp("--db", url, "report", "--recipe", "docs/studies/comparison-x.toml", "--format", "json",
                    cwd=tmp_path)
    assert by_name.returncode == by_file.returncode == 0, by_file.stderr
    assert json.loads(by_file.stdout)["rows"] == json.loads(by_name.stdout)["rows"]
    assert [r["run_ids"] for r in json.loads(by_file.stdout)["rows"]] == [[1]]  # not the other recipe's run
    missing = _tarp("--db", url, "report", "--recipe", "nowhere/gone.toml", cwd=tmp_path)
    assert missing.returncode == 2 and "no runs are tagged recipe=gone" in missing.stderr


def test_cli_table_default_path_and_bad_input(store_url, tmp_path):
    done = _tarp("--db", store_url, "report", "--plot", "transfer", "--task", "run", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "tarp-bc (finetuned)" in done.stdout and "450.0 [" in done.stdout
    assert "left out: 1 failed, 1 running" in done.stdout
    assert "wrote reports/transfer-dmc-run.png" in done.stdout
    _assert_curve_png(tmp_path / "reports" / "transfer-dmc-run.png")

    none = _tarp("--db", store_url, "report", "--suite", "metaworld", "--task", "run", cwd=tmp_path)
    assert none.returncode == 2
    assert none.stderr.strip() == "error: no transfer runs match kind=transfer suite=metaworld task=run"
    assert none.stdout == ""
