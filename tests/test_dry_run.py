"""`--dry-run` on pretrain and transfer: it prints the key and config a run would record, checked as the run
checks them, and records nothing; the run then made has that key, and a second dry run finds it done."""

import json
import sqlite3

from helpers import pretrain_squares, run_tarp

PRETRAIN = ["pretrain", "--method", "tarp-bc", "--steps", "3", "--set", "batch_size=4", "--set", "log_every=1",
            "--set", "checkpoint_every=0"]
TRANSFER = ["transfer", "--env", "dmc", "--task", "run", "--steps", "200", "--set", "sac.initial_steps=100",
            "--set", "eval_every=200", "--set", "eval_episodes=1", "--set", "episode_steps=25", "--set",
            "sac.batch_size=16", "--set", "sac.hidden=32", "--distractors", "none", "--threads", "1"]


def counts(db):
    with sqlite3.connect(db) as conn:
        return {t: conn.execute(f"select count(*) from {t}").fetchone()[0]
                for t in ("runs", "datasets", "metrics", "run_datasets")}


def dry(cwd, *args):
    shown = run_tarp(cwd, *args, "--dry-run", "--json")
    assert shown.returncode == 0, shown.stderr[-2000:]
    return json.loads(shown.stdout)


def test_a_dry_run_names_the_key_of_the_run_and_records_nothing(tmp_path):
    pretrain_squares(tmp_path)
    [planned] = dry(tmp_path, *PRETRAIN)
    assert not (tmp_path / "runs.db").exists()  # no store is made
    assert planned["state"] == "new" and planned["config"]["steps"] == 3 and len(planned["datasets"]) == 3

    made = run_tarp(tmp_path, *PRETRAIN, "--json")
    assert made.returncode == 0, made.stderr[-2000:]
    run_id = json.loads(made.stdout)["run_id"]
    db = tmp_path / "runs.db"
    with sqlite3.connect(db) as conn:
        key, config = conn.execute("select key, config from runs where id = ?", (run_id,)).fetchone()
    assert key == planned["key"] and json.loads(config) == planned["config"]

    before = counts(db)
    [again] = dry(tmp_path, *PRETRAIN)
    assert (again["state"], again["run_id"], again["key"]) == ("done", run_id, key)
    changed = dry(tmp_path, *PRETRAIN, "--set", "lr=0.0002")[0]
    assert changed["state"] == "new" and changed["key"] != key

    # Transfers: the oracle, and the encoder just pretrained (its key holds the encoder run's key).
    for encoder in ("oracle", str(run_id)):
        planned = dry(tmp_path, *TRANSFER, "--encoder", encoder, "--seeds", "0,1")
        assert [p["seed"] for p in planned] == [0, 1] and {p["state"] for p in planned} == {"new"}
        assert planned[0]["key"] != planned[1]["key"]
        assert counts(db) == before
    made = run_tarp(tmp_path, *TRANSFER, "--encoder", str(run_id), "--seeds", "0", "--json")
    assert made.returncode == 0, made.stderr[-2000:]
    transfer_id = json.loads(made.stdout)[0]["run_id"]
    with sqlite3.connect(db) as conn:
        key = conn.execute("select key from runs where id = ?", (transfer_id,)).fetchone()[0]
    assert key == planned[0]["key"]
    with sqlite3.connect(db) as conn:
        recorded = json.loads(conn.execute("select config from runs where id = ?", (transfer_id,)).fetchone()[0])
    assert {k: v for k, v in recorded.items() if k not in ("threads", "seed_batch")} == planned[0]["config"]
    before = counts(db)
    [again] = dry(tmp_path, *TRANSFER, "--encoder", str(run_id), "--seeds", "0")
    assert (again["state"], again["run_id"]) == ("done", transfer_id)
    assert counts(db) == before


def test_a_dry_run_refuses_what_the_run_refuses(tmp_path):
    pretrain_squares(tmp_path)
    bad = run_tarp(tmp_path, *PRETRAIN, "--set", "sampling=weird", "--dry-run")
    assert bad.returncode == 2 and "sampling" in bad.stderr, bad.stderr
    missing = run_tarp(tmp_path, *TRANSFER, "--encoder", "7", "--dry-run")
    assert missing.returncode == 2 and "no run with id 7" in missing.stderr and "no store there yet" in missing.stderr
    assert not (tmp_path / "runs.db").exists()
