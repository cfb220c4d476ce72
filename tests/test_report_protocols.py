"""`tarp report --table protocols`: what standardising a frozen encoder's features changes, paired by seed
(issue 34's readout, fixed before its runs finish)."""

import json

import numpy as np
import pytest

from tarp_core.report.curves import collect_transfer_curves
from tarp_core.report.protocols import protocol_rows
from tarp_core.report.stats import mean_ci
from tarp_core.store import Store

from helpers import run_tarp

STEPS = [0, 50_000, 90_000, 100_000, 110_000, 150_000]


def log_run(store, method, features, seed, values):
    config = {"representation": "frozen", "features": features, "algo": "sac"} if features else {"algo": "sac"}
    with store.run(kind="transfer", method=method, suite="dmc", task="run", seed=seed, config=config) as run:
        for step, value in zip(STEPS, values):
            run.log(step, {"eval/return": value})


@pytest.fixture
def store(tmp_path):
    store = Store(f"sqlite:///{tmp_path}/runs.db")
    rng = np.random.default_rng(0)
    for seed in range(4):
        base = rng.uniform(20, 40, len(STEPS))
        log_run(store, "atc", "standardised", seed, base + 10 + seed)
        if seed < 3:  # seed 3 ran standardised only: not a pair
            log_run(store, "atc", "raw", seed, base)
        log_run(store, "tarp-bc", "raw", seed, base)  # one protocol only: no row
    log_run(store, "scratch", None, 0, list(range(len(STEPS))))
    return store


def test_the_difference_is_paired_by_seed_over_the_window(store):
    [row] = protocol_rows(collect_transfer_curves(store), [100_000])
    assert (row.method, row.seeds) == ("atc", [0, 1, 2])
    diffs = np.array([10.0 + seed for seed in range(3)])  # the same draws under both: only the shift stays
    expected = mean_ci(diffs)
    [at] = row.at
    assert at.pairs == 3 and at.mean == pytest.approx(11.0)
    assert (at.ci_lo, at.ci_hi) == pytest.approx((expected.lo, expected.hi))


def test_the_cli_table_and_its_bad_input(store, tmp_path):
    done = run_tarp(tmp_path, "report", "--table", "protocols", "--at", "100000", "--json", timeout=120)
    assert done.returncode == 0, done.stderr
    [row] = json.loads(done.stdout)
    assert row["method"] == "atc" and row["at"][0]["mean"] == pytest.approx(11.0)
    shown = run_tarp(tmp_path, "report", "--table", "protocols", "--at", "100k", "--format", "markdown", timeout=120)
    assert "| atc | 3 | 11.0 [" in shown.stdout
    missing = run_tarp(tmp_path, "report", "--table", "protocols", timeout=120)
    assert missing.returncode == 2 and "--at" in missing.stderr


def test_scratch_with_and_without_the_shift_are_rows_of_their_own(tmp_path):
    store = Store(f"sqlite:///{tmp_path}/runs.db")
    for seed, augment in ((0, "shift"), (1, "shift"), (0, None)):  # None: a run from before sac.augment
        config = {"representation": "trained", "algo": "sac", **({"sac.augment": augment} if augment else {})}
        with store.run(kind="transfer", method="scratch", suite="dmc", task="run", seed=seed, config=config) as run:
            run.log(0, {"eval/return": 1.0})
    labels = {g.label: len(g.curves) for g in collect_transfer_curves(store)}
    assert labels == {"scratch": 2, "scratch (no shift)": 1}
    only_old = [r.id for r in store.list_runs(kind="transfer") if "sac.augment" not in r.config]
    assert {g.label for g in collect_transfer_curves(store, run_ids=only_old)} == {"scratch"}
