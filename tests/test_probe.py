"""Probing frozen encoders (tarp probe) and the probe report, on tiny real datasets and a real store.

`write_backgrounds` (also used by test_saliency) writes square datasets whose state, the square's
position, is visible in the frames, and whose background is tinted by a per-episode background id,
so both probe targets have something to find.
"""

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest
import torch
from PIL import Image

from helpers import SMALL, square_episode
from tarp_cli.context import state
from tarp_cli.main import app
from tarp_core.runs.pretrain import PretrainSpec
from tarp_core.runs.pretrain import run as pretrain_run
from tarp_core.runs.probe import ProbeSpec
from tarp_core.runs.probe import key as probe_key
from tarp_core.runs.probe import run as probe_run
from tarp_core.analysis import load_analysis_input, probe_summary, split_episodes, train_probe
from tarp_core.analysis.inputs import episode_frames
from tarp_core.data.hdf5 import DatasetWriter
from tarp_core.encoders import save_encoder
from tarp_core.errors import BadInput
from tarp_core.nets import ConvEncoder
from tarp_core.report.analysis import plot_probe, probe_rows
from tarp_core.store import Store

torch.set_num_threads(1)
TINTS = np.array([[90, 0, 0], [0, 90, 0], [0, 0, 90], [60, 60, 0]], np.uint8)
PROBE = {"steps": 300, "log_every": 100}


def write_backgrounds(path, task="walk", episodes=10, steps=30, seed=0, backgrounds=len(TINTS), size=SMALL):
    """A real dataset of square episodes; episode e shows background e % backgrounds (a tint of the noise)."""
    rng = np.random.default_rng(seed)
    attrs = {"suite": "dmc", "task": task, "policy": "expert", "seed": seed, "image_shape": (size, size, 3),
             "action_space": {"type": "box", "shape": [2], "low": [-1, -1], "high": [1, 1]},
             "distractors": "images", "supervision": "rewards"}
    with DatasetWriter(path, attrs) as writer:
        for e in range(episodes):
            ep = square_episode(rng, steps, -1.0 if task == "walk_back" else 1.0, True, size)
            b = e % backgrounds
            behind = ep.observations.max(-1, keepdims=True) < 200   # everything but the square
            obs = np.where(behind, ep.observations + TINTS[b], ep.observations).astype(np.uint8)
            writer.add_episode(dataclasses.replace(ep, observations=obs,
                                                   background_ids=np.full(steps + 1, b, np.int32)))
    return str(path)


def pretrained_encoder(folder, steps=150):
    """Two tinted square datasets, a store, and a tiny tarp-bc encoder pretrained on them."""
    files = [write_backgrounds(folder / f"{task}-expert.h5", task, seed=i)
             for i, task in enumerate(("walk", "walk_back"))]
    store = Store(f"sqlite:///{folder / 'runs.db'}")
    spec = PretrainSpec("tarp-bc", data=tuple(files), out=str(folder / "ckpt"), workspace=str(folder),
                        overrides={"steps": steps, "batch_size": 32, "log_every": 50, "threads": 1})
    return store, pretrain_run(spec, store).result["run_id"], files


def run_probe(encoder, target, store, files=(), **overrides):
    """One probe through the run layer (tarp_core.runs.probe); its run id."""
    return probe_run(ProbeSpec(str(encoder), target, data=tuple(map(str, files)), overrides=overrides), store).run_id


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    return pretrained_encoder(tmp_path_factory.mktemp("probe"))


def test_state_probe_beats_constant_features_and_lands_in_the_store(trained):
    store, encoder_run, files = trained
    result = probe_summary(store, run_probe(encoder_run, "state", store, **PROBE))
    mse = result["metrics"]["probe/state_mse"]

    # The same probe on constant features can only learn to predict the training mean.
    inp = load_analysis_input(store, encoder_run)
    train_eps, test_eps = split_episodes(inp.data.info.episodes, 0.2, 0)
    (train_f, _), (test_f, _) = episode_frames(inp.data, train_eps), episode_frames(inp.data, test_eps)
    states = torch.from_numpy(inp.data.states)
    constant = train_probe(torch.zeros(len(train_f), 8), states[train_f], torch.zeros(len(test_f), 8),
                           states[test_f], "state", {**PROBE, "batch_size": 64, "lr": 1e-3, "hidden": 32,
                                                     "layers": 2, "seed": 0})["probe/state_mse"]
    train_s, test_s = states[train_f].double(), states[test_f].double()
    predict_mean = float((((test_s - train_s.mean(0)) / train_s.std(0, unbiased=False)) ** 2).mean())
    assert constant == pytest.approx(predict_mean, abs=0.05)
    assert constant > 0.5
    assert mse < 0.5 * constant, (mse, constant)

    run = store.get_run(result["run_id"])
    assert (run.kind, run.method, run.parent_id, run.status) == ("probe", "tarp-bc", encoder_run, "completed")
    assert run.config["target"] == "state" and run.config["steps"] == 300 and run.config["seed"] == 0
    assert run.config["encoder"] == str(encoder_run) and run.config["encoder_checkpoint"].endswith("encoder.pt")
    # Default data: the datasets the pretrain run read.
    assert [d.path for d in store.run_datasets(run.id)] == [d.path for d in store.run_datasets(encoder_run)]
    assert [m.step for m in store.metrics(run.id, "probe/state_mse")] == [100, 200, 300]
    assert [m.step for m in store.metrics(run.id, "probe/train_loss")] == [100, 200, 300]
    last = store.last_metrics(run.id)
    assert {"probe/state_mse/0", "probe/state_mse/1", "probe/state_mse_train"} <= set(last)
    assert last["probe/state_mse"].value == pytest.approx(np.mean([last[f"probe/state_mse/{i}"].value
                                                                    for i in range(2)]))
    assert result["held_out_episodes"] == 4 and result["train_episodes"] == 16
    assert result["held_out_frames"] == 4 * 31

    # A recipe resuming finds the completed probe by its key: encoder, target, data and config.
    spec = ProbeSpec(str(encoder_run), "state", data=tuple(files), overrides={**PROBE, "steps": 300})
    assert store.find_by_key(probe_key(spec, store)).id == run.id
    assert store.find_by_key(probe_key(dataclasses.replace(spec, overrides={**PROBE, "steps": 301}), store)) is None
    assert store.find_by_key(probe_key(dataclasses.replace(spec, target="background"), store)) is None


def test_background_probe_beats_chance_when_the_background_is_visible(trained, tmp_path):
    store, encoder_run, files = trained
    result = probe_summary(store, run_probe("scratch", "background", store, files=files, **PROBE))
    m = result["metrics"]
    assert m["probe/background_classes"] == 4
    assert 0.25 <= m["probe/background_chance"] < 1.0
    assert m["probe/background_seen"] == 1.0   # 4 backgrounds, each in many training episodes
    assert m["probe/background_accuracy"] > m["probe/background_chance"] + 0.2, m
    run = store.get_run(result["run_id"])
    assert (run.method, run.parent_id, run.config["target"]) == ("scratch", None, "background")

    one = write_backgrounds(tmp_path / "walk-expert.h5", backgrounds=1, episodes=4, steps=5)
    before = len(store.list_runs())
    with pytest.raises(BadInput, match="one background"):
        run_probe(encoder_run, "background", store, files=[one], **PROBE)
    assert len(store.list_runs()) == before  # refused before a run starts


def test_probe_rows_and_plot(trained, tmp_path):
    store, encoder_run, files = trained
    for seed in (1, 2):
        run_probe(encoder_run, "state", store, **{**PROBE, "steps": 100, "seed": seed})
    run_probe(encoder_run, "background", store, **{**PROBE, "steps": 100, "seed": 1})
    rows = probe_rows(store, suite="dmc")
    state_rows = {r.method: r for r in rows if r.target == "state"}
    assert state_rows["tarp-bc"].seeds >= 2 and state_rows["tarp-bc"].metric == "probe/state_mse"
    tarp_bc = state_rows["tarp-bc"]
    assert tarp_bc.lo <= tarp_bc.mean <= tarp_bc.hi and np.isfinite(tarp_bc.lo)
    assert tarp_bc.mean == pytest.approx(np.mean(tarp_bc.values))
    background = [r for r in rows if r.target == "background"]
    assert all(r.chance is not None for r in background)
    # The ceiling: the share of held-out frames whose video a training episode showed, as the runs measured it.
    seen = [store.last_metrics(i)["probe/background_seen"].value for r in background for i in r.run_ids]
    assert background and background[0].ceiling == pytest.approx(np.mean(seen)) and 0 < background[0].ceiling <= 1
    json.dumps([r.to_json() for r in rows])  # NaN bounds of single-seed rows become null

    path = plot_probe(rows, tmp_path / "probe.png")
    with Image.open(path) as image:
        assert image.format == "PNG" and image.size[0] > 400
    with pytest.raises(BadInput, match="no probe results"):
        probe_rows(store, suite="metaworld")


def cli(db, monkeypatch, capsys, *args):
    """The real `tarp` entry point in this process, on the store at `db`: (exit code, stdout, stderr)."""
    monkeypatch.setattr(state, "_store", None)
    try:
        app(["--db", f"sqlite:///{db}", *args], prog_name="tarp")
        code = 0
    except SystemExit as err:
        code = err.code
    out = capsys.readouterr()
    return code, out.out, out.err


def test_cli_probe_and_its_bad_input(trained, tmp_path, monkeypatch, capsys):
    store, encoder_run, files = trained
    monkeypatch.chdir(tmp_path)
    code, out, err = cli(store.url.replace("sqlite:///", ""), monkeypatch, capsys, "probe", "--encoder",
                         str(encoder_run), "--target", "background", "--steps", "20", "--threads", "1", "--json")
    assert code == 0, err
    result = json.loads(out)
    assert result["method"] == "tarp-bc" and store.get_run(result["run_id"]).kind == "probe"
    assert set(result["metrics"]) >= {"probe/background_accuracy", "probe/background_chance", "probe/background_seen"}
    code, out, err = cli(store.url.replace("sqlite:///", ""), monkeypatch, capsys, "probe", "--encoder",
                         str(encoder_run), "--target", "state", "--steps", "20", "--threads", "1")
    assert code == 0, err
    assert "held-out state MSE (normalised per dimension)" in out and "per dimension:" in out

    code, _, err = cli(tmp_path / "runs.db", monkeypatch, capsys, "probe", "--encoder", "1", "--target", "colour")
    assert code == 2 and err.strip() == "error: unknown probe target 'colour'; accepted: state, background"
    code, _, err = cli(tmp_path / "runs.db", monkeypatch, capsys, "probe", "--encoder", "7", "--target", "state")
    assert code == 2 and "no run with id 7" in err
    code, _, err = cli(tmp_path / "runs.db", monkeypatch, capsys, "probe", "--encoder", "gone.pt", "--target", "state")
    assert code == 2 and "encoder checkpoint not found: gone.pt" in err
    # A checkpoint file from elsewhere has no recorded datasets: --data is needed.
    save_encoder(tmp_path / "other.pt", ConvEncoder(image_size=SMALL), "vae")
    code, _, err = cli(tmp_path / "runs.db", monkeypatch, capsys, "probe", "--encoder", "other.pt", "--target", "state")
    assert code == 2 and "--data" in err
    code, _, err = cli(tmp_path / "runs.db", monkeypatch, capsys, "probe", "--encoder", "other.pt", "--target", "state",
                       "--set", "width=3")
    assert code == 2 and "unknown hyperparameter 'width'" in err
    # An encoder for 64x64 images on 32x32 datasets.
    save_encoder(tmp_path / "big.pt", ConvEncoder(image_size=64), "vae")
    code, _, err = cli(tmp_path / "runs.db", monkeypatch, capsys, "probe", "--encoder", "big.pt", "--target", "state",
                       "--data", files[0])
    assert code == 2 and "64x64" in err and "the datasets hold 32x32" in err, err
    assert Store(f"sqlite:///{tmp_path / 'runs.db'}").list_runs() == []


def test_cli_exit_code_in_a_fresh_process(tmp_path):
    done = subprocess.run([sys.executable, "-m", "tarp_cli", "--db", f"sqlite:///{tmp_path}/runs.db", "probe",
                           "--encoder", "scratch", "--target", "pixels"], cwd=tmp_path, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert done.stderr.strip() == "error: unknown probe target 'pixels'; accepted: state, background"
