"""Job claims: one runner at a time per recipe job, on SQLite and PostgreSQL; two runners of one recipe
against one store make every run once."""

import json
import os
import subprocess
import sys
import threading
import time

import pytest

from helpers import REPO, walker_recipe
from postgres_fixtures import postgres_server, postgres_url  # noqa: F401 - fixtures
from tarp_core.recipes.claims import claimed
from tarp_core.store import Store


@pytest.fixture(params=["sqlite", "postgresql"])
def url(request, tmp_path):
    return f"sqlite:///{tmp_path}/runs.db" if request.param == "sqlite" else request.getfixturevalue("postgres_url")


def test_a_claim_is_held_renewed_released_and_taken_over_once_its_lease_ran_out(url):
    store = Store(url)
    assert store.claim_job("pretrain/atc", "a", lease_s=30) is None
    assert store.claim_job("pretrain/atc", "a", lease_s=30) is None          # its own: renewed
    holder = store.claim_job("pretrain/atc", "b", lease_s=30)
    assert holder is not None and f"pid {os.getpid()}" in holder
    assert store.renew_claims(["pretrain/atc"], "b") == 0                    # b holds nothing to renew
    store.release_claims(["pretrain/atc"], "b")                              # nor to release
    assert store.claim_job("pretrain/atc", "b") is not None
    store.release_claims(["pretrain/atc"], "a")
    assert store.claim_job("pretrain/atc", "b", lease_s=0.2) is None
    time.sleep(0.4)                                                          # b died: its lease runs out
    assert store.claim_job("pretrain/atc", "c") is None


def test_of_runners_claiming_one_job_at_once_exactly_one_wins(url):
    barrier, results = threading.Barrier(6), []

    def claim(owner):
        store = Store(url)
        barrier.wait()
        results.append(store.claim_job("transfer/run/seed0", owner))

    threads = [threading.Thread(target=claim, args=(f"runner-{i}",)) for i in range(6)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert sorted(r is None for r in results) == [False] * 5 + [True]


def test_a_waiting_runner_goes_on_once_the_holder_releases(tmp_path):
    store = Store(f"sqlite:///{tmp_path}/runs.db")
    order = []

    def second():
        with claimed(Store(store.url), ["collect/walk"], poll_s=0.05, waiting=lambda k, h: order.append("waits")):
            order.append("second runs")

    with claimed(store, ["collect/walk"]):
        thread = threading.Thread(target=second)
        thread.start()
        time.sleep(0.5)
        order.append("first done")
    thread.join(timeout=10)
    assert order == ["waits", "first done", "second runs"]


RECIPE = walker_recipe(["atc", "tarp-bc"], ["pretrained", "scratch"],
                       "[scales.tiny]\nseeds = [0, 1]\ntrained_encoder_seeds = [0, 1]")


def test_two_runners_of_one_recipe_against_one_store_make_every_run_once(tmp_path):
    recipe = tmp_path / "two-runners.toml"
    recipe.write_text(RECIPE)
    env = dict(os.environ, MUJOCO_GL="egl", TARP_DB=f"sqlite:///{tmp_path}/runs.db")
    env["PYTHONPATH"] = str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")
    command = [sys.executable, "-m", "tarp_cli", "experiment", "run", str(recipe), "--scale", "tiny", "--json"]
    runners = [subprocess.Popen(command, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True) for _ in range(2)]
    outputs = [runner.communicate(timeout=900) for runner in runners]
    for runner, (out, err) in zip(runners, outputs):
        assert runner.returncode == 0, err[-3000:]
    jobs = [{job["key"]: job for job in json.loads(out)["jobs"]} for out, _ in outputs]
    assert jobs[0].keys() == jobs[1].keys()
    for key in jobs[0]:  # both runners name the same run for every job; one of them made it
        assert jobs[0][key]["run_id"] == jobs[1][key]["run_id"], key
        assert sorted(j[key]["status"] for j in jobs) in (["done", "reused"], ["reused", "reused"]), key
    store = Store(f"sqlite:///{tmp_path}/runs.db")
    runs = store.list_runs()
    made = {job["run_id"] for job in jobs[0].values() if job["run_id"] is not None}
    assert {r.id for r in runs if r.kind in ("pretrain", "transfer")} <= made
    assert len([r for r in runs if r.kind == "transfer"]) == 6  # (atc, tarp-bc, scratch) x seeds 0, 1, once each
