"""The remaining bad inputs are one line and exit 2 (issue 35, item 9): a store whose pages are damaged, a
policy checkpoint without the entries it needs, data that no encoder could take."""

import os

import torch

from tarp_core.store import Store

from helpers import run_tarp


def test_a_damaged_store_is_one_line(tmp_path):
    store = Store(f"sqlite:///{tmp_path}/runs.db")
    for seed in range(150):
        with store.run(kind="transfer", method="oracle", suite="dmc", task="run", seed=seed,
                       config={"note": "x" * 400}) as run:
            run.log(0, {"eval/return": 1.0})
    del store
    path = tmp_path / "runs.db"
    with open(path, "r+b") as f:  # scribble over every other page after the schema's
        for page in range(3, os.path.getsize(path) // 4096 - 1, 2):
            f.seek(page * 4096 + 100)
            f.write(os.urandom(800))
    listed = run_tarp(tmp_path, "runs", "list", timeout=120)
    assert listed.returncode == 2, listed.stderr
    [line] = listed.stderr.strip().splitlines()
    assert "is damaged (" in line and "tarp runs backup" in line and "SELECT" not in line


def test_a_policy_checkpoint_without_its_sizes_is_refused(tmp_path):
    torch.save({"actor": {}}, tmp_path / "p.pt")
    done = run_tarp(tmp_path, "collect", "--tasks", "stand", "--episodes", "1", "--policy",
                    f"checkpoint:{tmp_path / 'p.pt'}", timeout=120)
    assert done.returncode == 2 and "is not an expert checkpoint: it has no 'state_dim'" in done.stderr, done.stderr
    assert "Traceback" not in done.stderr


def test_data_no_encoder_could_take_is_refused_before_it_is_collected(tmp_path):
    done = run_tarp(tmp_path, "collect", "--tasks", "stand", "--episodes", "1", "--set", "env.image_size=16",
                    timeout=120)
    assert done.returncode == 2 and "power of two >= 32, got 16" in done.stderr, done.stderr
    assert not list(tmp_path.glob("datasets/**/*.h5*"))


def test_a_seed_given_twice_is_refused_in_one_place_at_every_entry(tmp_path):
    """`--seeds 0,1,0` on the CLI, a TransferSpec and the learner's train_seeds: one check, one message."""
    import pytest

    from tarp_core.config import sac_config
    from tarp_core.errors import BadInput
    from tarp_core.runs import transfer
    from tarp_core.runs.transfer.learners import train_seeds

    done = run_tarp(tmp_path, "transfer", "--encoder", "oracle", "--seeds", "0,1,0", timeout=120)
    assert done.returncode == 2 and "--seeds names 0 more than once: 0,1,0" in done.stderr, done.stderr
    assert "Traceback" not in done.stderr and not (tmp_path / "runs.db").exists()
    store = Store(f"sqlite:///{tmp_path}/other.db")
    with pytest.raises(BadInput, match="seeds names 2 more than once"):
        transfer.check(transfer.TransferSpec("dmc", "oracle", task="run", seeds=(2, 2)), store)
    with pytest.raises(BadInput, match="seeds: none given"):
        transfer.check(transfer.TransferSpec("dmc", "oracle", task="run", seeds=()), store)
    with pytest.raises(BadInput, match="seeds names 3 more than once"):
        train_seeds("dmc", "run", "oracle", sac_config("dmc"), [3, 3], store=store, checkpoint_root=tmp_path / "c")
    assert store.list_runs() == []
