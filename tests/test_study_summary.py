"""The walker study's summary (tarp_core/report/study.py), as `tarp demo` shows it: the table fills in
as the study's runs complete, with the ratio to scratch once scratch has runs."""

from tarp_core.report.study import AT_STEPS, STUDY_RECIPE, study_summary
from tarp_core.store import Store

GRID = list(range(0, 200_001, 50_000))


def _tagged_transfer(store, method, seed, slope):
    with store.run(kind="transfer", method=method, suite="dmc", task="run", seed=seed, config={"size": "small"}) as run:
        for step in GRID:
            run.log(step, {"eval/return": slope * step / 1000})
    store.tag_run(run.id, {"recipe": STUDY_RECIPE})
    return run.id


def _row(table, method):
    return next(line for line in table.splitlines() if f"| {method} |" in line)


def test_the_summary_fills_in_as_runs_complete(tmp_path):
    store = Store(f"sqlite:///{tmp_path / 'runs.db'}")
    for seed in range(2):
        _tagged_transfer(store, "tarp-bc", seed, 1.4)
    first = study_summary(store, tmp_path / "reports")
    assert first.runs == 2 and first.probe_table is None
    assert "scratch" not in first.transfer_table and "140.0" in _row(first.transfer_table, "tarp-bc")  # at 100k
    for seed in range(2):
        _tagged_transfer(store, "scratch", seed, 0.3)
    done = study_summary(store, tmp_path / "reports")
    assert done.runs == 4 and done.completed == 4 and [p.name for p in done.plots] == ["transfer-dmc-run.png"]
    header = done.transfer_table.splitlines()[0]
    assert f"{AT_STEPS[0]:,} / scratch's" in header
    assert "4.67" in _row(done.transfer_table, "tarp-bc")  # 140 / 30 at 100k
    assert done.plots[0].stat().st_size > 10_000


def test_runs_of_other_recipes_are_not_the_study(tmp_path):
    store = Store(f"sqlite:///{tmp_path / 'runs.db'}")
    _tagged_transfer(store, "tarp-bc", 0, 1.0)
    with store.run(kind="transfer", method="atc", suite="dmc", task="run", seed=0, config={}) as other:
        other.log(0, {"eval/return": 1.0})
    summary = study_summary(store, tmp_path)
    assert summary.runs == 1 and "atc" not in summary.transfer_table


def test_the_demo_ends_with_the_study_read_from_a_copy_of_its_store(tmp_path, capsys):
    from tarp_cli.demo_cmd import _show_study

    source = tmp_path / "study.db"
    store = Store(f"sqlite:///{source}")
    for seed in range(2):
        _tagged_transfer(store, "tarp-bc", seed, 1.4)
        _tagged_transfer(store, "scratch", seed, 0.3)
    store.close()
    before = source.read_bytes()
    demo = tmp_path / "demo"
    demo.mkdir()
    _show_study(source, demo)
    out = capsys.readouterr().out
    assert "4 of its recipe's runs completed" in out and "the same table: tarp --db" in out and "4.67" in _row(out, "tarp-bc")
    assert (demo / "reports" / "walker-study" / "transfer-dmc-run.png").is_file()
    assert source.read_bytes() == before  # read from a copy: the study's own file is not touched
    _show_study(tmp_path / "missing.db", demo)
    assert "no study store at" in capsys.readouterr().out
