"""Meta-World's report: each task divided by its best return, then averaged over tasks per seed; and the
success-rate metric. Hand-computed numbers on a real SQLite store."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tarp_core.report import format_markdown, transfer_report
from tarp_core.report.normalise import ALL_TASKS
from tarp_core.store import Store

REPO = Path(__file__).resolve().parents[1]

# (method, task, seed) -> return at steps 0 and 1000; the best on button-press-wall is 80, on door-unlock 40.
CURVES = {
    ("tarp-bc", "button-press-wall", 0): (0.0, 80.0),
    ("tarp-bc", "button-press-wall", 1): (0.0, 40.0),
    ("tarp-bc", "door-unlock", 0): (10.0, 40.0),
    ("tarp-bc", "door-unlock", 1): (10.0, 20.0),
    ("atc", "button-press-wall", 0): (0.0, 20.0),
    ("atc", "door-unlock", 0): (0.0, 10.0),
    ("atc", "door-unlock", 1): (0.0, 30.0),  # seed 1 has no button-press-wall run: not in the average
}


@pytest.fixture(scope="module")
def store_url(tmp_path_factory):
    url = f"sqlite:///{tmp_path_factory.mktemp('mw')}/runs.db"
    store = Store(url)
    for (method, task, seed), (start, end) in CURVES.items():
        with store.run(kind="transfer", method=method, suite="metaworld", task=task, seed=seed, config={}) as run:
            run.log(0, {"eval/return": start, "eval/success": 0.0})
            run.log(1000, {"eval/return": end, "eval/success": 1.0 if end >= 40 else 0.0})
    return url


def _rows(report):
    return {(r.task, r.method): r for r in report.rows}


def test_each_task_is_divided_by_its_best_return_and_averaged_per_seed(store_url):
    report = transfer_report(Store(store_url), suite="metaworld", normalise=True)
    assert report.best == {"metaworld/button-press-wall": 80.0, "metaworld/door-unlock": 40.0}
    rows = _rows(report)
    assert rows[("button-press-wall", "tarp-bc")].return_last_mean == pytest.approx((1.0 + 0.5) / 2)
    assert rows[("door-unlock", "atc")].return_last_mean == pytest.approx((0.25 + 0.75) / 2)
    # per seed: tarp-bc seed 0 (1.0 + 1.0) / 2, seed 1 (0.5 + 0.5) / 2; at step 0 seed 0 is (0 + 0.25) / 2
    mean = rows[(ALL_TASKS, "tarp-bc")]
    assert (mean.seeds, mean.return_last_mean) == (2, pytest.approx(0.75))
    assert mean.auc_mean_return == pytest.approx(((0.125 + 1.0) / 2 + (0.125 + 0.5) / 2) / 2)
    assert len(mean.run_ids) == 4  # the runs behind the average
    atc = rows[(ALL_TASKS, "atc")]
    assert atc.seeds == 1 and atc.return_last_mean == pytest.approx((0.25 + 0.25) / 2)


def test_success_metric_and_cli_defaults_to_normalised_for_metaworld(store_url, tmp_path):
    rows = _rows(transfer_report(Store(store_url), suite="metaworld", metric="eval/success"))
    assert rows[("door-unlock", "tarp-bc")].return_last_mean == pytest.approx(0.5)
    assert (ALL_TASKS, "tarp-bc") not in rows  # not normalised: no average over tasks
    titles = format_markdown(list(rows.values()), "eval/success").splitlines()[0]
    assert "success rate @ last step" in titles and "mean success rate" in titles and "return" not in titles

    env = dict(os.environ, TARP_DB=store_url, PYTHONPATH=str(REPO))
    out = subprocess.run([sys.executable, "-m", "tarp_cli", "report", "--suite", "metaworld", "--json"],
                         cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    tasks = {(r["task"], r["method"]): r for r in data["rows"]}
    assert tasks[(ALL_TASKS, "tarp-bc")]["return_last_mean"] == pytest.approx(0.75)
    bad = subprocess.run([sys.executable, "-m", "tarp_cli", "report", "--metric", "speed"], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "accepted: return, success" in bad.stderr
