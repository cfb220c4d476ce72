"""`tarp runs list` and `tarp runs show` on a real SQLite store."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from tarp_cli import context
from tarp_cli.main import app
from tarp_core.store import Store

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def fresh_cli_store(monkeypatch):
    # get_store() keeps the first store it opens for the whole process; each test has its own.
    monkeypatch.setattr(context.state, "_store", None)


@pytest.fixture
def url(tmp_path):
    return f"sqlite:///{tmp_path}/runs.db"


@pytest.fixture
def filled(tmp_path, url):
    """A pretrain run with metrics, a dataset and a checkpoint; two transfer runs from it."""
    with Store(url) as store:
        collect = store.start_run("collect", method="expert", suite="dmc", task="walk", seed=0)
        collect.finish()
        dataset = store.register_dataset(tmp_path / "walk.h5", "dmc", "walk", "expert", 20, 10000,
                                         123456, "sha256:feed", collect_run_id=collect.id)
        with store.run(kind="pretrain", method="tarp-bc", suite="dmc", seed=0,
                       config={"lr": 0.0001, "batch_size": 128, "tasks": ["stand", "walk"]}) as pre:
            pre.use_dataset(dataset)
            for step in range(0, 300, 100):
                pre.log(step, {"loss": 1.0 / (step + 1), "grad_norm": 2.5})
            pre.set_checkpoint(tmp_path / "encoder.pt")
            pre.add_artifact("checkpoint", tmp_path / "encoder.pt")
        with store.run(kind="transfer", method="tarp-bc", suite="dmc", task="run", seed=0,
                       parent_id=pre.id) as ok:
            ok.log(1000, {"eval/return": 12.5})
        failed = store.start_run("transfer", method="tarp-bc", suite="dmc", task="run", seed=1,
                                 parent_id=pre.id)
        failed.finish("failed", "RuntimeError: diverged")
    return {"collect": collect.id, "pretrain": pre.id, "ok": ok.id, "failed": failed.id,
            "dataset": dataset}


def invoke(url, *args):
    result = CliRunner().invoke(app, ["--db", url, "runs", *args])
    assert result.exit_code == 0, (result.output, result.exception)
    return result.output


def run_tarp(cwd, *args):
    """The real entry point in a fresh process, so that exit codes are the ones users see."""
    env = {key: value for key, value in os.environ.items() if key != "TARP_DB"}
    env["PYTHONPATH"] = str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")
    return subprocess.run([sys.executable, "-m", "tarp_cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=60)


def test_list_shows_a_table_of_runs(url, filled):
    output = invoke(url, "list")
    lines = output.splitlines()
    header = next(line for line in lines if line.split()[:2] == ["id", "kind"])
    assert header.split() == ["id", "kind", "method", "suite", "task", "seed", "status", "started",
                              "duration", "parent"]
    failed_row = next(line for line in lines if line.split() and line.split()[0] == str(filled["failed"]))
    assert failed_row.split()[1:7] == ["transfer", "tarp-bc", "dmc", "run", "1", "failed"]
    assert failed_row.split()[-1] == str(filled["pretrain"])


def test_list_filters_and_json(url, filled):
    rows = json.loads(invoke(url, "list", "--kind", "transfer", "--json"))
    assert [r["id"] for r in rows] == [filled["ok"], filled["failed"]]
    assert rows[1]["status"] == "failed" and rows[1]["error"] == "RuntimeError: diverged"
    assert rows[0]["parent_id"] == filled["pretrain"]
    assert [r["id"] for r in json.loads(invoke(url, "list", "--status", "failed", "--json"))] == \
        [filled["failed"]]
    assert json.loads(invoke(url, "list", "--suite", "metaworld", "--json")) == []
    assert "no runs match these filters" in invoke(url, "list", "--method", "vae")


def test_empty_store(url):
    assert "no runs in sqlite:///" in invoke(url, "list")


def test_show_prints_fields_config_last_metrics_datasets_artifacts(tmp_path, url, filled):
    output = invoke(url, "show", str(filled["pretrain"]))
    for expected in ("pretrain", "tarp-bc", "completed", "loss", "grad_norm", "checkpoint", "code version"):
        assert expected in output, expected
    lines = [line.split() for line in output.splitlines()]
    assert ["batch_size", "128"] in lines and ["tasks", '["stand",', '"walk"]'] in lines
    unfolded = "".join(output.split())  # long paths are folded over lines, never cut
    assert str(tmp_path / "walk.h5") in unfolded and str(tmp_path / "encoder.pt") in unfolded
    loss_row = next(line for line in output.splitlines() if line.split()[:1] == ["loss"])
    assert loss_row.split()[1:] == ["200", "0.00497512"]  # the last of the three loss values
    assert f"{filled['ok']}, {filled['failed']}" in output  # derived runs


def test_show_json(url, filled):
    shown = json.loads(invoke(url, "show", str(filled["pretrain"]), "--json"))
    assert shown["run"]["config"] == {"lr": 0.0001, "batch_size": 128, "tasks": ["stand", "walk"]}
    assert shown["metrics"]["loss"] == {"step": 200, "value": pytest.approx(1 / 201)}
    assert [d["id"] for d in shown["datasets"]] == [filled["dataset"]]
    assert shown["datasets"][0]["collect_run_id"] == filled["collect"]
    assert [a["kind"] for a in shown["artifacts"]] == ["checkpoint"]
    assert shown["children"] == [filled["ok"], filled["failed"]]
    failed = json.loads(invoke(url, "show", str(filled["failed"]), "--json"))
    assert failed["run"]["error"] == "RuntimeError: diverged" and failed["metrics"] == {}


def test_unknown_run_id_exits_2_with_one_line(tmp_path, url, filled):
    result = run_tarp(tmp_path, "--db", url, "runs", "show", "999")
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [f"error: no run with id 999 in {url}"]
    assert result.stdout == ""


def test_bad_kind_and_bad_url_exit_2(tmp_path, url):
    result = run_tarp(tmp_path, "--db", url, "runs", "list", "--kind", "train")
    assert result.returncode == 2
    assert result.stderr.strip() == ("error: unknown run kind 'train'; accepted: collect, expert, "
                                     "pretrain, transfer, probe")
    result = run_tarp(tmp_path, "--db", "runs.db", "runs", "list")
    assert result.returncode == 2 and "bad store URL 'runs.db'" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_default_db_is_runs_db_in_the_working_directory(tmp_path):
    result = run_tarp(tmp_path, "runs", "list", "--json")
    assert result.returncode == 0 and json.loads(result.stdout) == []
    assert (tmp_path / "runs.db").exists()


def test_a_run_whose_heartbeat_stopped_lists_as_abandoned(tmp_path, url, filled):
    import sqlite3

    with Store(url) as store:
        dead = store.start_run("transfer", method="atc", suite="dmc", task="run", seed=2)
        alive = store.start_run("transfer", method="atc", suite="dmc", task="run", seed=3)
        dead._stop_heartbeat()
    with sqlite3.connect(tmp_path / "runs.db") as conn:  # its process died an hour ago
        conn.execute("UPDATE runs SET heartbeat_at = datetime('now', '-1 hour') WHERE id = ?", (dead.id,))
    rows = json.loads(invoke(url, "list", "--status", "abandoned", "--json"))
    assert [(r["id"], r["status"]) for r in rows] == [(dead.id, "abandoned")]
    assert [r["id"] for r in json.loads(invoke(url, "list", "--status", "running", "--json"))] == [alive.id]
    row = next(line for line in invoke(url, "list").splitlines() if line.split()[:1] == [str(dead.id)])
    assert row.split()[6] == "abandoned"
    assert "abandoned" in invoke(url, "show", str(dead.id))
    alive.finish()
