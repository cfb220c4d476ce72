"""`tarp runs list` and `tarp runs show` on a real SQLite store and a real PostgreSQL database
(tests/postgres_fixtures.py: skipped, with the reason, where no server can be started)."""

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

from postgres_fixtures import postgres_server, postgres_url  # noqa: F401 - fixtures

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def fresh_cli_store(monkeypatch):
    # get_store() keeps the first store it opens for the whole process; each test has its own.
    monkeypatch.setattr(context.state, "_store", None)


@pytest.fixture(params=["sqlite", "postgresql"])
def url(request, tmp_path):
    """The same test on a fresh SQLite file and on a fresh PostgreSQL database."""
    return f"sqlite:///{tmp_path}/runs.db" if request.param == "sqlite" else request.getfixturevalue("postgres_url")


def shown(url):
    """The store's URL as tarp prints it (a password hidden, the driver named)."""
    with Store(url) as store:
        return store.display_url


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
    expected = f"no runs in {shown(url)}"  # the store made (and migrated) by a writer first
    assert " ".join(invoke(url, "list").split()) == expected  # rich wraps a long URL


def test_listing_a_store_that_is_not_there_makes_none(tmp_path):
    result = run_tarp(tmp_path, "--db", f"sqlite:///{tmp_path}/runs.db", "runs", "list")
    assert result.returncode == 2 and "no store at" in result.stderr
    assert not (tmp_path / "runs.db").exists()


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
    assert result.stderr.strip().splitlines() == [f"error: no run with id 999 in {shown(url)}"]
    assert result.stdout == ""


def test_bad_kind_and_bad_url_exit_2(tmp_path, url):
    shown(url)  # the store exists
    result = run_tarp(tmp_path, "--db", url, "runs", "list", "--kind", "train")
    assert result.returncode == 2
    assert result.stderr.strip() == ("error: unknown run kind 'train'; accepted: collect, expert, "
                                     "pretrain, transfer, probe")
    result = run_tarp(tmp_path, "--db", "runs.db", "runs", "list")
    assert result.returncode == 2 and "bad store URL 'runs.db'" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_default_db_is_runs_db_in_the_working_directory(tmp_path):
    with Store(f"sqlite:///{tmp_path}/runs.db") as store:
        store.start_run("collect", method="expert", suite="dmc", task="walk", seed=0).finish("completed")
    result = run_tarp(tmp_path, "runs", "list", "--json")
    assert result.returncode == 0 and [r["task"] for r in json.loads(result.stdout)] == ["walk"]


def test_a_run_whose_heartbeat_stopped_lists_as_abandoned(tmp_path, url, filled):
    from datetime import datetime, timedelta, timezone

    from sqlalchemy import update

    from tarp_core.store.sql import RUNS

    with Store(url) as store:
        dead = store.start_run("transfer", method="atc", suite="dmc", task="run", seed=2)
        alive = store.start_run("transfer", method="atc", suite="dmc", task="run", seed=3)
        dead._stop_heartbeat()
        with store._engine.begin() as conn:  # its process died an hour ago
            conn.execute(update(RUNS).where(RUNS.c.id == dead.id).values(
                heartbeat_at=datetime.now(timezone.utc) - timedelta(hours=1)))
    rows = json.loads(invoke(url, "list", "--status", "abandoned", "--json"))
    assert [(r["id"], r["status"]) for r in rows] == [(dead.id, "abandoned")]
    assert [r["id"] for r in json.loads(invoke(url, "list", "--status", "running", "--json"))] == [alive.id]
    row = next(line for line in invoke(url, "list").splitlines() if line.split()[:1] == [str(dead.id)])
    assert row.split()[6] == "abandoned"
    assert "abandoned" in invoke(url, "show", str(dead.id))
    alive.finish()


def test_db_postgresql_works_through_the_cli_and_bad_servers_are_one_line(tmp_path, postgres_server, postgres_url):
    plain = postgres_url.replace("postgresql+psycopg://", "postgresql://")
    with Store(plain) as store:
        store.start_run("probe", method="linear", suite="dmc").finish()
    result = run_tarp(tmp_path, "--db", plain, "runs", "list", "--json")
    assert result.returncode == 0, result.stderr
    assert [(r["kind"], r["status"]) for r in json.loads(result.stdout)] == [("probe", "completed")]
    env_result = subprocess.run([sys.executable, "-m", "tarp_cli", "runs", "show", "1", "--json"], cwd=tmp_path,
                                env={**os.environ, "TARP_DB": plain,
                                     "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")},
                                capture_output=True, text=True, timeout=60)
    assert env_result.returncode == 0 and json.loads(env_result.stdout)["run"]["method"] == "linear"

    from tarp_core.store.local_postgres import free_port

    database = postgres_url.rsplit("/", 1)[1]
    for bad, reason in [(postgres_server.url(database, port=free_port()), "Connection refused"),
                        (postgres_server.url(database, password="not-the-password"), "password authentication failed"),
                        (postgres_server.url("no_such_db"), 'database "no_such_db" does not exist'),
                        (f"postgresql://tarp@nosuchhost.invalid/{database}", "nosuchhost.invalid")]:
        result = run_tarp(tmp_path, "--db", bad, "runs", "list")
        assert result.returncode == 2, (bad, result.stderr)
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: cannot open store postgresql+psycopg://"), lines
        assert reason in lines[0] and "not-the-password" not in lines[0], lines
        assert result.stdout == ""
