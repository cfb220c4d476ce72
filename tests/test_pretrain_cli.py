"""`tarp pretrain` end to end on tiny real datasets laid out as `tarp collect` leaves them."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from helpers import pretrain_squares, write_squares
from tarp_cli.context import state
from tarp_cli.main import app
from tarp_core.encoders import load_encoder
from tarp_core.errors import BadInput
from tarp_core.store import Store

REPO = Path(__file__).resolve().parents[1]
TINY = ["--set", "batch_size=8", "--set", "log_every=2", "--set", "checkpoint_every=2"]


def tarp(cwd, *args):
    """The real entry point in a fresh process, so that exit codes are the ones users see."""
    env = dict(os.environ, TARP_DB=f"sqlite:///{cwd / 'runs.db'}")
    env["PYTHONPATH"] = str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")
    return subprocess.run([sys.executable, "-m", "tarp_cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=120)


def collected(root: Path, rewards=True):
    """datasets/dmc/<task>-expert.h5 for the three pretrain tasks, plus a random-policy walk file."""
    folder = pretrain_squares(root, rewards=rewards)
    write_squares(folder / "walk-random.h5", "walk", episodes=1, steps=6, seed=9, policy="random")
    return folder


def invoke(cwd: Path, monkeypatch, *args):
    """The command in this process (BadInput surfaces as the result's exception)."""
    monkeypatch.chdir(cwd)
    monkeypatch.setattr(state, "_store", None)  # the store of this test's --db, not a cached one
    return CliRunner().invoke(app, ["--db", f"sqlite:///{cwd / 'runs.db'}", "pretrain", *args])


def test_pretrain_finds_the_suites_datasets_and_records_the_run(tmp_path):
    collected(tmp_path)
    done = tarp(tmp_path, "pretrain", "--method", "tarp-bc", "--steps", "4", "--json", *TINY)
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary["suite"] == "dmc" and summary["tasks"] == ["stand", "walk", "walk_back"]
    assert summary["datasets"] == [f"datasets/dmc/{t}-expert.h5" for t in ("stand", "walk", "walk_back")]
    assert summary["steps"] == 4 and set(summary["metrics"]) >= {"loss", "bc/mse", "bc/mse_mean_action"}
    run_id = summary["run_id"]
    assert summary["checkpoint"] == f"checkpoints/pretrain-{run_id}/encoder.pt"

    store = Store(f"sqlite:///{tmp_path / 'runs.db'}")
    record = store.get_run(run_id)
    assert (record.kind, record.method, record.suite, record.status) == ("pretrain", "tarp-bc", "dmc", "completed")
    assert record.config["steps"] == 4 and record.config["batch_size"] == 8
    assert sorted(Path(d.path).name for d in store.run_datasets(run_id)) == [
        "stand-expert.h5", "walk-expert.h5", "walk_back-expert.h5"]
    assert [m.step for m in store.metrics(run_id, "bc/mse")] == [2, 4]
    encoder, ckpt = load_encoder(run_id, store=store, env="dmc")
    assert ckpt["method"] == "tarp-bc" and encoder.spec["frame_stack"] == 3

    from tarp_core.objectives import OBJECTIVES

    unknown = tarp(tmp_path, "pretrain", "--method", "simclr")
    assert unknown.returncode == 2
    assert unknown.stderr.strip() == f"error: unknown method 'simclr'; accepted: {', '.join(sorted(OBJECTIVES))}"


def test_atc_on_a_folder_and_a_finished_out_folder_is_not_continued(tmp_path, monkeypatch):
    folder = collected(tmp_path, rewards=False)
    out = tmp_path / "ckpt"
    first = invoke(tmp_path, monkeypatch, "--method", "atc", "--data", str(folder), "--steps", "2",
                   "--out", str(out), "--json", *TINY)
    assert first.exit_code == 0, first.output
    summary = json.loads(first.stdout)
    assert len(summary["datasets"]) == 4 and summary["tasks"] == ["stand", "walk", "walk_back"]
    assert "atc/accuracy" in summary["metrics"] and summary["resumed"] is False

    # A new run never continues a finished run's checkpoint, with or without other settings.
    for steps in ("2", "4"):
        again = invoke(tmp_path, monkeypatch, "--method", "atc", "--data", str(folder), "--steps", steps,
                       "--out", str(out), *TINY)
        assert isinstance(again.exception, BadInput), again.output
        assert str(out) in str(again.exception) and "\n" not in str(again.exception)
    assert len(Store(f"sqlite:///{tmp_path / 'runs.db'}").list_runs(kind="pretrain")) == 1


def test_an_interrupted_run_resumes_as_itself_from_its_out_folder(tmp_path, monkeypatch):
    from tarp_core.runs.pretrain import PretrainSpec, run

    def pretrain(store, method, files, overrides, out, progress=None):
        spec = PretrainSpec(method, data=tuple(files), overrides=overrides, out=str(out), workspace=str(tmp_path))
        return run(spec, store, *([progress] if progress else [])).result

    monkeypatch.chdir(tmp_path)
    files = [str(f) for f in sorted(collected(tmp_path, rewards=False).glob("*-expert.h5"))]
    store = Store(f"sqlite:///{tmp_path / 'runs.db'}")
    overrides = {"steps": 6, "batch_size": 8, "log_every": 1, "checkpoint_every": 2, "threads": 1}

    def stop_at_3(phase, done, total, **fields):
        if phase.startswith("pretrain") and done == 3:
            raise KeyboardInterrupt

    try:
        pretrain(store, "atc", files, overrides, tmp_path / "out", progress=stop_at_3)
    except KeyboardInterrupt as err:
        assert any("--out" in note for note in err.__notes__)
    (killed,) = store.list_runs(kind="pretrain")
    assert killed.status == "interrupted" and [m.step for m in store.metrics(killed.id, "loss")] == [1, 2, 3]

    # Other settings do not continue it; the same ones continue the same run.
    with pytest.raises(BadInput, match="with another config"):
        pretrain(store, "atc", files, {**overrides, "lr": 1e-3}, tmp_path / "out")
    with pytest.raises(BadInput, match="other datasets"):
        pretrain(store, "atc", files[:2], overrides, tmp_path / "out")
    result = pretrain(store, "atc", files, {**overrides, "threads": 2}, tmp_path / "out")
    assert result["run_id"] == killed.id and result["resumed"] and result["steps"] == 6
    assert [r.id for r in store.list_runs(kind="pretrain")] == [killed.id]
    assert store.get_run(killed.id).status == "completed"
    assert [m.step for m in store.metrics(killed.id, "loss")] == [1, 2, 3, 4, 5, 6]  # step 3 logged once


def test_two_stores_in_one_folder_never_share_a_checkpoint(tmp_path):
    """Run ids start at 1 in every store: the second store's run 1 must train, log and write its own
    encoder, not hand on the first store's (checkpoints/pretrain-1/ is taken)."""
    collected(tmp_path, rewards=False)
    args = ("pretrain", "--method", "atc", "--steps", "30", "--json", "--set", "batch_size=8", "--set", "log_every=10")
    a = tarp(tmp_path, "--db", "sqlite:///a.db", *args)
    assert a.returncode == 0, a.stderr
    first = json.loads(a.stdout)
    assert first["checkpoint"] == "checkpoints/pretrain-1/encoder.pt"
    before = (tmp_path / first["checkpoint"]).read_bytes()

    b = tarp(tmp_path, "--db", "sqlite:///b.db", *args)
    assert b.returncode == 0, b.stderr
    second = json.loads(b.stdout)
    store_b = Store(f"sqlite:///{tmp_path / 'b.db'}")
    assert second["run_id"] == 1 and second["steps"] == 30 and not second["resumed"]
    assert second["checkpoint"] == f"checkpoints/pretrain-1-{store_b.uid[:8]}/encoder.pt"
    assert [m.step for m in store_b.metrics(1, "loss")] == [10, 20, 30]
    assert (tmp_path / first["checkpoint"]).read_bytes() == before

    # The first store's encoder analysed in the second store has no parent there (its run 1 is another run).
    from tarp_core.analysis.inputs import load_analysis_input

    store_a = Store(f"sqlite:///{tmp_path / 'a.db'}")
    data = [str(tmp_path / "datasets" / "dmc" / "walk-expert.h5")]
    assert load_analysis_input(store_a, str(tmp_path / first["checkpoint"]), data).parent_run == 1
    assert load_analysis_input(store_b, str(tmp_path / first["checkpoint"]), data).parent_run is None

    # Pointing the second store at the first store's folder is refused in one line (exit 2).
    taken = tarp(tmp_path, "--db", "sqlite:///b.db", *args, "--out", "checkpoints/pretrain-1")
    assert taken.returncode == 2
    assert taken.stderr.strip().startswith("error: checkpoints/pretrain-1 holds the files of run 1 of store")
    assert len(taken.stderr.strip().splitlines()) == 1


def test_bad_input_is_refused_before_a_run_starts(tmp_path, monkeypatch):
    result = invoke(tmp_path, monkeypatch, "--method", "atc")
    assert isinstance(result.exception, BadInput)
    assert "run `tarp collect --env dmc --tasks stand,walk,walk_back` first" in str(result.exception)

    result = invoke(tmp_path, monkeypatch, "--method", "atc", "--env", "dmx")
    assert isinstance(result.exception, BadInput) and "unknown env 'dmx'" in str(result.exception)

    result = invoke(tmp_path, monkeypatch, "--method", "atc", "--data", "nothing.h5")
    assert isinstance(result.exception, BadInput) and "not found: nothing.h5" in str(result.exception)

    collected(tmp_path)
    result = invoke(tmp_path, monkeypatch, "--method", "atc", "--set", "atc.shift=3")
    assert isinstance(result.exception, BadInput) and "unknown hyperparameter 'atc.shift'" in str(result.exception)
    result = invoke(tmp_path, monkeypatch, "--method", "atc", "--set", "sampling=episode")
    assert isinstance(result.exception, BadInput) and "unknown sampling 'episode'" in str(result.exception)
    assert Store(f"sqlite:///{tmp_path / 'runs.db'}").list_runs() == []


def test_target_task_data_is_refused_unless_allowed(tmp_path, monkeypatch):
    """A folder that also holds the target task's data (the imitation recipe collects run-expert.h5)
    is refused in one line before a run starts; --allow-target-data trains on it and says so in the config."""
    folder = collected(tmp_path)
    write_squares(folder / "run-expert.h5", "run", episodes=1, steps=6, seed=5)
    result = invoke(tmp_path, monkeypatch, "--method", "atc", "--data", str(folder), "--steps", "2", *TINY)
    assert isinstance(result.exception, BadInput)
    message = str(result.exception)
    assert "\n" not in message and "run-expert.h5 holds data of run, a target task of dmc" in message
    assert "--allow-target-data" in message
    store = Store(f"sqlite:///{tmp_path / 'runs.db'}")
    assert store.list_runs() == []

    allowed = invoke(tmp_path, monkeypatch, "--method", "atc", "--data", str(folder), "--steps", "2",
                     "--allow-target-data", "--json", *TINY)
    assert allowed.exit_code == 0, allowed.output
    summary = json.loads(allowed.stdout)
    assert "run" in summary["tasks"]
    assert store.get_run(summary["run_id"]).config["allow_target_data"] is True

    # The default data (no --data) never picks the target task's file.
    default = invoke(tmp_path, monkeypatch, "--method", "atc", "--steps", "2", "--json", *TINY)
    assert default.exit_code == 0, default.output
    assert json.loads(default.stdout)["tasks"] == ["stand", "walk", "walk_back"]
