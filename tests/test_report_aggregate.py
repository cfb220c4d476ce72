"""rliable's aggregates (IQM, mean, optimality gap, stratified bootstrap), steps to X% of the best final
return, finetune/algo grouping and `tarp report --table aggregate|--plot finetune`, on plain arrays and
on a real SQLite store whose numbers are worked out by hand below."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from tarp_core.errors import BadInput
from tarp_core.report import build_aggregate_rows, transfer_report, write_finetune_plots
from tarp_core.report.aggregate import (aggregate_mean, iqm, iqm_of, mean_of, optimality_gap,
                                        optimality_gap_of, steps_to_fraction, stratified_bootstrap,
                                        stratified_resamples)
from tarp_core.report.aggregate_table import format_aggregate_csv, format_aggregate_markdown
from tarp_core.report.curves import run_label
from tarp_core.report.style import (KNOWN_COLOURS, assign_colours, assign_dashes, legend_order, method_family,
                                    split_data_variant, split_label, variant_marker)
from tarp_core.store import Store

REPO = Path(__file__).resolve().parents[1]


# ---- the statistics on plain arrays -------------------------------------------------------------

def test_iqm_is_the_25_percent_trimmed_mean_over_runs_and_tasks():
    assert iqm([np.arange(100)]) == pytest.approx(np.arange(25, 75).mean())
    # two tasks of 4 runs: 8 scores, 2 cut from each end -> 3, 4, 5, 6
    assert iqm([[4, 1, 3, 2], [8, 6, 5, 7]]) == pytest.approx(4.5)
    # 10 scores: int(2.5) = 2 cut from each end, as scipy.stats.trim_mean does
    assert iqm([[100, 0, 1, 2, 3, 4, 5, 6, 7, -50]]) == pytest.approx(np.mean([1, 2, 3, 4, 5, 6]))
    assert iqm([[1.0, 2.0, 9.0]]) == pytest.approx(4.0)  # under 4 scores nothing is cut


def test_mean_is_over_task_means_and_optimality_gap_over_all_scores():
    assert aggregate_mean([[1, 2, 3], [10]]) == pytest.approx(6.0)  # not the flat mean 4
    # max(1 - s, 0): 0.5, 0 (1.2 counts as 1), 0.1, 1.0
    assert optimality_gap([[0.5, 1.2], [0.9, 0.0]]) == pytest.approx(0.4)
    assert optimality_gap([[2.0, 3.0]]) == 0.0
    assert optimality_gap([[0.5]], gamma=2.0) == pytest.approx(1.5)


def test_stratified_bootstrap_never_mixes_tasks():
    strata = [np.array([0.0, 1.0, 2.0]), np.array([100.0, 101.0])]
    a, b = stratified_resamples(strata, n_resamples=500, seed=3)
    assert a.shape == (500, 3) and b.shape == (500, 2)
    assert set(np.unique(a)) == {0.0, 1.0, 2.0} and set(np.unique(b)) == {100.0, 101.0}
    # tasks constant inside but far apart: resampling within each task changes nothing, so the
    # intervals have no width (pooling the runs would move the IQM between 5 and 9)
    constant = [[5.0, 5.0, 5.0], [9.0, 9.0]]
    for stat in (iqm_of, mean_of):
        est = stratified_bootstrap(constant, stat)
        assert est.lo == est.value == est.hi
    assert stratified_bootstrap(constant, mean_of).value == pytest.approx(7.0)


def test_stratified_bootstrap_interval_by_hand_and_for_one_run():
    # one task, runs [0, 1]: resampled means are 0, 0.5, 1 with probability 1/4, 1/2, 1/4, so the 95%
    # percentile interval is [0, 1]; an 80% one lies inside (0, 1)
    est = stratified_bootstrap([[0.0, 1.0]], mean_of, n_resamples=4000)
    assert (est.value, est.lo, est.hi) == (0.5, 0.0, 1.0)
    narrow = stratified_bootstrap([[0.0, 1.0]], mean_of, confidence=0.4, n_resamples=4000)
    assert narrow.lo == narrow.hi == 0.5
    one = stratified_bootstrap([[0.7], [0.3]], mean_of)
    assert one.value == pytest.approx(0.5) and np.isnan(one.lo) and np.isnan(one.hi)


def test_intervals_contain_the_point_estimate_and_are_reproducible():
    rng = np.random.default_rng(7)
    strata = [rng.normal(mu, 0.2, size=5) for mu in (0.3, 0.6, 0.8, 1.1)]
    for stat in (iqm_of, mean_of, optimality_gap_of):
        est = stratified_bootstrap(strata, stat)
        assert est.lo <= est.value <= est.hi and est.lo < est.hi
        assert stratified_bootstrap(strata, stat) == est


def test_steps_to_fraction_of_the_best_final():
    curves = {"fast": ([0, 1000, 2000, 3000], [0.0, 50.0, 80.0, 100.0]),
              "slow": ([0, 1000, 2000, 3000], [0.0, 20.0, 40.0, 60.0])}
    target, steps = steps_to_fraction(curves, 0.8)
    assert target == pytest.approx(80.0) and steps == {"fast": 2000.0, "slow": None}
    target, steps = steps_to_fraction(curves, 0.5)
    assert steps == {"fast": 1000.0, "slow": 3000.0}
    assert steps_to_fraction({"a": ([0, 1], [-5.0, -3.0])}, 0.8) == (None, {"a": None})
    with pytest.raises(ValueError):
        steps_to_fraction(curves, 0.0)


def test_labels_group_finetuned_and_non_default_algorithms():
    assert run_label("tarp-bc", {"finetune": True}) == "tarp-bc (finetuned)"
    assert run_label("tarp-bc", {"algo": "sac"}) == run_label("tarp-bc", {"algo": "ppo"}) == "tarp-bc"
    assert run_label("tarp-bc", {"algo": "sqil"}) == "tarp-bc (sqil)"
    assert run_label("tarp-v", {"algo": "sqil", "finetune": True}) == "tarp-v (sqil, finetuned)"
    assert split_label("tarp-v (sqil, finetuned)") == ("tarp-v", "sqil", True)
    assert split_label("pred-r+o") == ("pred-r+o", None, False)
    assert [variant_marker(l) for l in ("a", "a (finetuned)", "a (sqil)", "a (sqil, finetuned)")] == [None, "o", "^",
                                                                                                     "s"]
    assert len(set(assign_dashes(["a", "a (finetuned)", "a (sqil)"]).values())) == 1  # variants keep the dash
    assert method_family("policy-bc") == "task-induced"
    for method in ("tarp-bc", "tarp-v", "tarp-v+bc", "tarp-cql", "tarp-bisim", "policy-bc"):
        r, g, b = (int(KNOWN_COLOURS[method][i:i + 2], 16) for i in (1, 3, 5))
        assert b > r and b > g, method  # task-induced: blues



def test_every_method_is_distinguishable_its_family_keeps_its_hue():
    import colorsys

    from tarp_core.report.style import FAMILY_ORDER, KNOWN_DASHES

    methods = list(KNOWN_COLOURS)
    dashes = assign_dashes(methods)
    assert len(set(KNOWN_COLOURS.values())) == len(methods)  # vae and pred-r+o were both brown
    hls = {m: colorsys.rgb_to_hls(*(int(KNOWN_COLOURS[m][i:i + 2], 16) / 255 for i in (1, 3, 5))) for m in methods}
    for family in FAMILY_ORDER[:3]:
        members = [m for m in methods if method_family(m) == family]
        assert len({str(dashes[m]) for m in members}) == len(members), family  # one dash each
        lightness = sorted(hls[m][1] for m in members)
        assert min(b - a for a, b in zip(lightness, lightness[1:])) >= 0.05, family  # and a lightness each
        hues = [hls[m][0] for m in members if hls[m][2] > 0.15]  # the saturated ones (greys have no hue)
        assert not hues or max(hues) - min(hues) < 0.08, family  # one hue
    assert set(KNOWN_DASHES) == set(methods)
    others = assign_dashes(["pooled", "resnet", "atc"])  # outside encoders take the free patterns in turn
    assert others["pooled"] != others["resnet"]


def test_data_variants_keep_the_method_and_get_ordered_shades():
    labels = ["tarp-bc [15 tasks]", "tarp-bc [3 tasks]", "tarp-bc [9 tasks]", "atc", "scratch"]
    assert split_label("tarp-bc (finetuned) [random]") == ("tarp-bc", None, True)
    assert split_data_variant("tarp-bc (finetuned) [random]") == ("tarp-bc (finetuned)", "random")
    assert legend_order(labels) == ["tarp-bc [3 tasks]", "tarp-bc [9 tasks]", "tarp-bc [15 tasks]", "atc", "scratch"]
    colours = assign_colours(labels)
    shades = [colours[f"tarp-bc [{n} tasks]"] for n in (3, 9, 15)]
    assert len(set(shades)) == 3  # one shade per variant, darkest first
    brightness = [sum(int(c[i:i + 2], 16) for i in (1, 3, 5)) for c in shades]
    assert brightness == sorted(brightness)
    assert colours["atc"] == KNOWN_COLOURS["atc"] and colours["scratch"] == KNOWN_COLOURS["scratch"]
    assert assign_colours(["vae [expert]"]) == {"vae [expert]": KNOWN_COLOURS["vae"]}  # one variant: its colour

# ---- a real store --------------------------------------------------------------------------------

STEPS = [0, 1000, 2000, 3000, 4000]
# (method, task) -> final return per seed; every curve is linear from 0 at step 0 to its final value.
# The best on run is 100 and on walk 200, so normalised finals are:
#   tarp-bc .8 .9 1 on both tasks: IQM of 6 cuts 1 from each end -> (.8 + .9 + .9 + 1) / 4 = .9, mean .9,
#           optimality gap (.2 + .1 + 0) * 2 / 6 = .1
#   atc run .4 .5 .6, walk .5 .6 .7: IQM (.5 + .5 + .6 + .6) / 4 = .55, mean (.5 + .6) / 2 = .55, gap 2.7 / 6 = .45
#   scratch one seed: .2 on both
FINALS = {
    ("tarp-bc", "run"): [80.0, 90.0, 100.0], ("tarp-bc", "walk"): [160.0, 180.0, 200.0],
    ("atc", "run"): [40.0, 50.0, 60.0], ("atc", "walk"): [100.0, 120.0, 140.0],
    ("scratch", "run"): [20.0], ("scratch", "walk"): [40.0],
}
# Steps to X% on the mean over tasks (normalised, per seed, then over seeds): tarp-bc .9 * k/4, atc .55 * k/4;
# X = 60%: target .54 -> tarp-bc at k = 3 (.675), atc at k = 4 (.55); X = 80%: .72 -> tarp-bc 4000, atc never.


def linear(final):
    return [final * k / 4 for k in range(5)]


def fill_store(url):
    """The runs above, plus variants on run: tarp-bc finetuned (2 seeds), tarp-bc with SQIL (1 seed)."""
    store = Store(url)
    for (method, task), finals in FINALS.items():
        for seed, final in enumerate(finals):
            config = {"finetune": False, "algo": "sac"} if seed == 0 else {"finetune": False}
            with store.run(kind="transfer", method=method, suite="dmc", task=task, seed=seed, config=config) as run:
                for step, value in zip(STEPS, linear(final)):
                    run.log(step, {"eval/return": value})
    for seed, final in enumerate((95.0, 85.0)):
        with store.run(kind="transfer", method="tarp-bc", suite="dmc", task="run", seed=seed,
                       config={"finetune": True}) as run:
            for step, value in zip(STEPS, linear(final)):
                run.log(step, {"eval/return": value})
    with store.run(kind="transfer", method="tarp-bc", suite="dmc", task="run", seed=0,
                   config={"finetune": False, "algo": "sqil"}) as run:
        for step, value in zip(STEPS, linear(70.0)):
            run.log(step, {"eval/return": value})
    store.close()
    return url


@pytest.fixture(scope="module")
def store_url(tmp_path_factory):
    return fill_store(f"sqlite:///{tmp_path_factory.mktemp('aggregate')}/runs.db")


@pytest.fixture(scope="module")
def rows(store_url):
    groups = transfer_report(Store(store_url), suite="dmc").groups
    return {r.method: r for r in build_aggregate_rows(groups, fraction=0.6)}


def test_aggregate_rows_match_hand_computed_numbers(rows):
    assert list(rows) == ["tarp-bc", "tarp-bc (finetuned)", "tarp-bc (sqil)", "atc", "scratch"]
    bc, atc, scratch = rows["tarp-bc"], rows["atc"], rows["scratch"]
    assert (bc.tasks, bc.runs, len(bc.run_ids)) == (2, 6, 6)
    assert bc.iqm == pytest.approx(0.9) and bc.mean == pytest.approx(0.9)
    assert bc.optimality_gap == pytest.approx(0.1)
    assert atc.iqm == pytest.approx(0.55) and atc.mean == pytest.approx(0.55)
    assert atc.optimality_gap == pytest.approx(0.45)
    for r in (bc, atc):
        assert r.iqm_ci_lo <= r.iqm <= r.iqm_ci_hi and r.mean_ci_lo <= r.mean <= r.mean_ci_hi
        assert r.optimality_gap_ci_lo <= r.optimality_gap <= r.optimality_gap_ci_hi
    assert atc.iqm_ci_hi < bc.iqm_ci_lo  # the intervals separate the methods
    assert scratch.iqm == pytest.approx(0.2) and scratch.iqm_ci_lo is None  # one run per task
    assert (bc.steps_to_fraction, atc.steps_to_fraction) == (3000, 4000)
    assert bc.steps_to_fraction_by_task == {"run": 3000, "walk": 3000}
    assert atc.steps_to_fraction_by_task == {"run": None, "walk": 4000}  # per task: 50 < .6 * 90 on run
    fine = rows["tarp-bc (finetuned)"]
    assert (fine.tasks, fine.runs, fine.mean) == (1, 2, pytest.approx(0.9))
    # no seed on every task of the suite: no mean-over-tasks curve to measure, unlike "never"
    assert fine.steps_to_fraction is None and not fine.steps_measured and atc.steps_measured
    assert fine.steps_to_fraction_by_task == {"run": 3000}
    assert rows["tarp-bc (sqil)"].mean == pytest.approx(0.7)


def test_default_fraction_never_reached_and_raw_scores(store_url):
    groups = transfer_report(Store(store_url), suite="dmc").groups
    by = {r.method: r for r in build_aggregate_rows(groups)}
    assert by["tarp-bc"].steps_to_fraction == 4000 and by["atc"].steps_to_fraction is None
    raw = {r.method: r for r in build_aggregate_rows(groups, normalise=False, gap=False)}
    assert raw["tarp-bc"].iqm == pytest.approx((90 + 100 + 160 + 180) / 4)
    assert raw["tarp-bc"].mean == pytest.approx((90 + 180) / 2) and raw["tarp-bc"].optimality_gap is None
    md = format_aggregate_markdown(list(by.values())).splitlines()
    assert "IQM score / best return [95% CI]" in md[0] and "env steps to 80% of best final" in md[0]
    assert any(line.startswith("| dmc | atc | 2 | 6 | 0.550 [") and line.endswith("| never |") for line in md)
    csv_text = format_aggregate_csv(list(by.values()))
    assert csv_text.splitlines()[0].startswith("suite,method,tasks,runs,normalised,reference,iqm,")
    assert "run=4000 walk=4000" in csv_text


def _assert_png_with_colour(path, hex_colour, min_pixels=200):
    img = Image.open(path)
    img.verify()
    pixels = np.asarray(Image.open(path).convert("RGB"), dtype=np.float64)
    colour = np.array([int(hex_colour[i:i + 2], 16) for i in (1, 3, 5)])
    assert (np.abs(pixels - colour).max(axis=2) < 12).sum() > min_pixels


def test_finetune_plot_only_where_finetuned_runs_are(store_url, tmp_path):
    report = transfer_report(Store(store_url), suite="dmc")
    paths = write_finetune_plots(report, out=tmp_path)
    assert [p.name for p in paths] == ["finetune-dmc-run.png"]
    _assert_png_with_colour(paths[0], KNOWN_COLOURS["tarp-bc"])
    with pytest.raises(BadInput, match="no finetuned transfer runs.*--finetune"):
        write_finetune_plots(transfer_report(Store(store_url), task="walk"), out=tmp_path)


def _tarp(*args, cwd):
    env = {**os.environ, "MUJOCO_GL": "egl", "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "tarp_cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=120)


def test_cli_aggregate_table_and_finetune_plot(store_url, tmp_path):
    done = _tarp("--db", store_url, "report", "--table", "aggregate", "--fraction", "0.6", "--json",
                 "--plot", "finetune", "--out", str(tmp_path / "ft.png"), cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    doc = json.loads(done.stdout)
    assert doc["table"] == "aggregate" and doc["plots"] == [str(tmp_path / "ft.png")]
    by = {r["method"]: r for r in doc["rows"]}
    assert by["tarp-bc"]["iqm"] == pytest.approx(0.9) and by["atc"]["optimality_gap"] == pytest.approx(0.45)
    assert by["tarp-bc"]["steps_to_fraction"] == 3000 and by["scratch"]["iqm_ci_lo"] is None
    _assert_png_with_colour(tmp_path / "ft.png", KNOWN_COLOURS["tarp-bc"])

    text = _tarp("--db", store_url, "report", "--table", "aggregate", cwd=tmp_path)
    assert text.returncode == 0, text.stderr
    assert "aggregate over seeds and tasks" in text.stdout and "tarp-bc (finetuned)" in text.stdout
    flat = " ".join(text.stdout.split())
    assert "dmc/run best 100.0" in flat and "dmc/walk best 200.0" in flat and "never" in text.stdout
    assert "no expert reference: `tarp expert eval --env dmc --task run` records one" in flat

    for args, message in ((("--table", "median"), "table"), (("--fraction", "1.5"), "--fraction"),
                          (("--plot", "finetune", "--task", "walk"), "no finetuned transfer runs")):
        bad = _tarp("--db", store_url, "report", *args, cwd=tmp_path)
        assert bad.returncode == 2 and message in bad.stderr, bad.stderr
