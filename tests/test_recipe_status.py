"""`tarp experiment show` says which of a recipe's runs the store holds, found by key as the runner finds them:
the first walker study's store still reads as done under the recipe that pins its protocol (issue 33)."""

import collections
import shutil
from pathlib import Path

from tarp_core.recipes import load_recipe
from tarp_core.recipes.status import recipe_status
from tarp_core.store import Store

from helpers import run_tarp

STUDY = Path(__file__).resolve().parents[1] / "docs" / "studies" / "walker-study.db"


def test_a_copy_of_the_first_walker_study_reads_as_done(tmp_path):
    shutil.copy(STUDY, tmp_path / "walker-study.db")  # no dataset or checkpoint file of it is here
    states = recipe_status(load_recipe("walker-study"), "medium", Store(f"sqlite:///{tmp_path}/walker-study.db"),
                           root=tmp_path)
    assert collections.Counter(s.state for s in states) == {"done": 118}
    by_stage = collections.Counter(s.job.stage for s in states)
    assert by_stage == {"collect": 4, "pretrain": 9, "transfer": 51, "probe": 54}


def test_an_empty_store_has_its_collections_to_do_and_the_rest_waiting(tmp_path):
    states = recipe_status(load_recipe("walker-study"), "tiny", Store(f"sqlite:///{tmp_path}/runs.db"), root=tmp_path)
    assert {s.state for s in states if not s.job.needs} == {"todo"}  # collections, the oracle and scratch
    assert {s.state for s in states if s.job.needs} == {"waiting"}
    assert {s.job.stage for s in states if not s.job.needs} == {"collect", "transfer"}


def test_show_prints_the_states_and_makes_no_store(tmp_path):
    shutil.copy(STUDY, tmp_path / "study.db")
    shown = run_tarp(tmp_path, "--db", f"sqlite:///{tmp_path}/study.db", "experiment", "show", "walker-study",
                     "--scale", "medium", timeout=300)
    assert shown.returncode == 0, shown.stderr
    assert "118 runs; in the store: 118 done" in shown.stdout and "done       run" in shown.stdout, shown.stdout[:600]
    plan_only = run_tarp(tmp_path / "..", "--db", f"sqlite:///{tmp_path}/none.db", "experiment", "show",
                         "walker-study", "--scale", "tiny", timeout=300)
    assert plan_only.returncode == 0 and "no store here" in plan_only.stdout
    assert not (tmp_path / "none.db").exists()


def test_a_recipe_runs_each_features_protocol_and_pins_its_settings(tmp_path):
    from helpers import walker_recipe

    text = walker_recipe(["tarp-bc", "tarp-cql"], ["pretrained", "scratch"]).replace(
        'tasks = "target"', 'tasks = "target"\nfeatures = ["standardised", "raw"]\nset = {"sac.augment" = "none"}', 1)
    text = text.replace('data = "expert"\n', 'data = "expert"\nset = {"lr" = 0.0005, "tarp-cql" = {"cql.alpha" = 2.0}}\n', 1)
    (tmp_path / "both.toml").write_text(text)
    from tarp_core.recipes import plan

    jobs = plan(load_recipe(str(tmp_path / "both.toml")), "tiny")
    transfers = {j.key: j for j in jobs if j.stage == "transfer"}
    assert {"transfer tarp-bc (standardised) run seed 0", "transfer tarp-bc (raw) run seed 0",
            "transfer scratch run seed 0"} <= set(transfers)
    assert transfers["transfer tarp-bc (raw) run seed 0"].params["features"] == "raw"
    assert transfers["transfer tarp-bc (raw) run seed 0"].tags["features"] == "raw"
    assert transfers["transfer scratch run seed 0"].params["features"] is None
    assert all(j.params["overrides"]["sac.augment"] == "none" for j in transfers.values())
    pretrain = {j.params["method"]: j.params["overrides"] for j in jobs if j.stage == "pretrain"}
    assert pretrain["tarp-cql"]["cql.alpha"] == 2.0 and pretrain["tarp-cql"]["lr"] == 0.0005
    assert "cql.alpha" not in pretrain["tarp-bc"] and pretrain["tarp-bc"]["lr"] == 0.0005
    (tmp_path / "bad.toml").write_text(text.replace('["standardised", "raw"]', '["whitened"]'))
    import pytest

    from tarp_core.errors import BadInput

    with pytest.raises(BadInput, match="unknown recipe bad: \\[transfer\\] features 'whitened'"):
        load_recipe(str(tmp_path / "bad.toml"))


def test_transfers_that_replay_frames_batch_only_the_seeds_memory_holds(monkeypatch):
    import os

    from tarp_core.recipes import plan
    from tarp_core.recipes.runner import _units

    jobs = [j for j in plan(load_recipe("walker-study-v2"), "medium") if j.stage == "transfer"]
    sizes = lambda units, source: [len(u) for u in units if u[0].params["source"] == source]  # noqa: E731
    pages = {"SC_PAGE_SIZE": 4096, "SC_PHYS_PAGES": 24 * 2 ** 30 // 4096}  # 24 GiB
    monkeypatch.setattr(os, "sysconf", lambda name: pages[name])
    assert sizes(_units(jobs, 1), "scratch") == [2, 2, 1]  # 4.9 GB of replay a seed: 2 in half of 24 GiB
    assert sizes(_units(jobs, 2), "scratch") == [1] * 5
    assert sizes(_units(jobs, 1), "tarp-bc") == [5, 5]  # features: every seed in one batch (each protocol)
    small = [j for j in plan(load_recipe("walker-study-v2"), "tiny") if j.stage == "transfer"]
    assert sizes(_units(small, 1), "scratch") == [1]  # one seed at tiny scale
    doom = [j for j in plan(load_recipe("doom-study"), "medium") if j.stage == "transfer"]
    assert sizes(_units(doom, 2), "tarp-bc") == [1] * 5  # PPO trains seeds one after another: a job each
    assert sizes(_units(doom, 1), "scratch") == [1] * 5


def test_an_unfinished_run_is_shown_with_the_step_it_reached(tmp_path):
    import sqlite3

    shutil.copy(STUDY, tmp_path / "study.db")
    with sqlite3.connect(tmp_path / "study.db") as conn:
        run_id = conn.execute("select id from runs where kind = 'transfer' and status = 'completed' "
                              "order by id limit 1").fetchone()[0]
        last = conn.execute("select max(step) from metrics where run_id = ?", (run_id,)).fetchone()[0]
        conn.execute("update runs set status = 'interrupted' where id = ?", (run_id,))
    states = recipe_status(load_recipe("walker-study"), "medium", Store(f"sqlite:///{tmp_path}/study.db",
                                                                        read_only=True), root=tmp_path)
    [unfinished] = [s for s in states if s.state == "unfinished"]
    assert (unfinished.run_id, unfinished.step) == (run_id, last) and last > 0
    assert collections.Counter(s.state for s in states) == {"done": 117, "unfinished": 1}
    shown = run_tarp(tmp_path, "--db", f"sqlite:///{tmp_path}/study.db", "experiment", "show", "walker-study",
                     "--scale", "medium", "--json", timeout=300)
    assert shown.returncode == 0, shown.stderr
    import json

    [row] = [r for r in json.loads(shown.stdout) if r["state"] == "unfinished"]
    assert (row["run_id"], row["step"]) == (run_id, last)
