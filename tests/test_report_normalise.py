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


def test_the_markdown_table_keeps_three_decimals_of_normalised_scores_and_one_of_returns(store_url):
    def cell(report, task, method):  # the "return @ last step" cell of one row
        line = next(l for l in format_markdown(report.rows).splitlines() if f"| {task} | {method} |" in l)
        return line.split("|")[5].strip()

    normalised = transfer_report(Store(store_url), suite="metaworld", normalise=True)
    # seeds 0.25, 0.75: 0.5 +- t(1) * 0.354 / sqrt(2), t(1) = 12.71 (two seeds know little); not "0.5 [-2.7, 3.7]"
    assert cell(normalised, "door-unlock", "atc") == "0.500 [-2.677, 3.677]"
    assert cell(normalised, ALL_TASKS, "atc").startswith("0.250")
    raw = transfer_report(Store(store_url), suite="metaworld")
    assert cell(raw, "door-unlock", "atc") == "20.0 [-107.1, 147.1]"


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


# ---- fixed references: the expert's evaluated return -------------------------------------------------

def _transfer(store, method, task, seed, final):
    with store.run(kind="transfer", method=method, suite="dmc", task=task, seed=seed, config={}) as run:
        run.log(0, {"eval/return": 0.0})
        run.log(1000, {"eval/return": final})
        return run.id


def _expert_refs(store):
    """dmc/run: a `tarp expert eval` record (500); dmc/walk: a full-episode expert collection (mean 400)."""
    from tarp_core.report.normalise import EXPERT_EVAL_METHOD, EXPERT_RETURN_KEY

    with store.run(kind="expert", method=EXPERT_EVAL_METHOD, suite="dmc", task="run", seed=0,
                   config={"episodes": 3, "policy": "expert"}) as run:
        run.log(3, {EXPERT_RETURN_KEY: 500.0})
    with store.run(kind="collect", method="expert", suite="dmc", task="walk", seed=0,
                   config={"episodes": 2, "max_steps": 60}) as run:  # short episodes: not a reference
        run.log(0, {"episode/return": 5.0})
    with store.run(kind="collect", method="expert", suite="dmc", task="walk", seed=0,
                   config={"episodes": 2, "max_steps": None}) as run:
        for k, value in enumerate((300.0, 500.0)):
            run.log(k, {"episode/return": value})


def test_a_new_run_does_not_move_the_others_scores_under_expert_references(tmp_path):
    from tarp_core.report import build_aggregate_rows
    from tarp_core.report.normalise import references

    store = Store(f"sqlite:///{tmp_path / 'runs.db'}")
    _expert_refs(store)
    for seed, (run_final, walk_final) in enumerate(((250.0, 200.0), (400.0, 300.0))):
        _transfer(store, "tarp-bc", "run", seed, run_final)
        _transfer(store, "tarp-bc", "walk", seed, walk_final)

    def scores(by):
        groups = transfer_report(store, suite="dmc").groups
        refs = references(groups, by, store)
        return refs, {r.method: r for r in build_aggregate_rows(groups, refs=refs)}

    refs, before = scores("expert")
    assert {k: (r.by, r.value) for k, r in refs.items()} == {("dmc", "run"): ("expert", 500.0),
                                                            ("dmc", "walk"): ("expert", 400.0)}
    assert "expert eval run 1" in refs[("dmc", "run")].source and "collect run 3" in refs[("dmc", "walk")].source
    # tarp-bc scores: run 0.5, 0.8; walk 0.5, 0.75
    assert before["tarp-bc"].mean == pytest.approx((0.65 + 0.625) / 2) and before["tarp-bc"].reference == "expert"
    _, best_before = scores("best")

    _transfer(store, "atc", "run", 0, 900.0)  # a better run arrives
    _, after = scores("expert")
    assert after["tarp-bc"].mean == before["tarp-bc"].mean and after["tarp-bc"].iqm == before["tarp-bc"].iqm
    _, best_after = scores("best")
    assert best_after["tarp-bc"].mean < best_before["tarp-bc"].mean  # the paper's best-run convention moves
    assert best_after["tarp-bc"].reference == "best"


def test_cli_names_its_references_and_falls_back_or_refuses_without_one(tmp_path):
    store = Store(f"sqlite:///{tmp_path / 'runs.db'}")
    _expert_refs(store)
    for task, final in (("run", 250.0), ("walk", 200.0), ("stand", 100.0)):  # stand has no expert reference
        _transfer(store, "tarp-bc", task, 0, final)
    env = dict(os.environ, TARP_DB=store.url, PYTHONPATH=str(REPO))

    def tarp(*args):
        return subprocess.run([sys.executable, "-m", "tarp_cli", "report", "--table", "aggregate", *args],
                              cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)

    done = tarp("--json")
    assert done.returncode == 0, done.stderr
    doc = json.loads(done.stdout)
    assert doc["references"]["dmc/run"] == {"by": "expert", "value": 500.0, "source": "expert eval run 1, 3 episodes",
                                            "run_id": 1}
    stand = doc["references"]["dmc/stand"]
    assert stand["by"] == "best" and stand["value"] == 100.0
    assert "no expert reference: `tarp expert eval --env dmc --task stand` records one" in stand["source"]
    assert doc["rows"][0]["reference"] == "expert, best"

    text = tarp()
    assert text.returncode == 0, text.stderr
    assert "scores / expert, best return on the task" in text.stdout
    assert "dmc/run expert 500.0 (expert eval run 1, 3 episodes)" in " ".join(text.stdout.split())

    strict = tarp("--normalise-by", "expert")
    assert strict.returncode == 2 and len(strict.stderr.strip().splitlines()) == 1
    assert "no expert reference for dmc/stand in the store: `tarp expert eval --env dmc --task stand`" in strict.stderr
    best = tarp("--normalise-by", "best", "--json")
    assert best.returncode == 0 and json.loads(best.stdout)["rows"][0]["reference"] == "best"
    bad = tarp("--normalise-by", "median")
    assert bad.returncode == 2 and "accepted: expert, best" in bad.stderr


def test_expert_eval_records_the_reference(tmp_path):
    from tarp_core.report.normalise import expert_reference
    from tarp_core.runs.expert import evaluate

    store = Store(f"sqlite:///{tmp_path / 'runs.db'}")
    (row,) = evaluate("dmc", ["stand"], episodes=1, seed=3, store=store)
    ref = expert_reference(store, "dmc", "stand")
    assert ref.by == "expert" and ref.run_id == row["run_id"] and ref.value == pytest.approx(row["mean_return"])
    assert row["mean_return"] > 100  # the shipped expert stands
    run = store.get_run(row["run_id"])
    assert (run.kind, run.method, run.task, run.status) == ("expert", "eval", "stand", "completed")
