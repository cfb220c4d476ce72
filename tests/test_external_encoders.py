"""Encoders from outside tarp (issue 37): a TorchScript file or a plug-in evaluated under tarp's protocol, and
`tarp encoders export`, whose file transfers exactly as the run it came from."""

import pickle

import numpy as np
import pytest
import torch
from torch import nn

from tarp_core.encoder_export import export_torchscript
from tarp_core.encoders import save_encoder
from tarp_core.errors import BadInput
from tarp_core.external_encoders import identity, is_external, load_external
from tarp_core.nets import ConvEncoder
from tarp_core.runs.transfer import TransferSpec, keys, run
from tarp_core.store import Store

from helpers import one_thread, pretrain_squares, run_tarp  # noqa: F401 - fixture
from test_plugins import install

TINY = {"steps": 240, "sac.initial_steps": 80, "eval_every": 120, "eval_episodes": 1, "sac.hidden": 32,
        "sac.batch_size": 16, "eval_episode_steps": 20, "episode_steps": 40, "log_every": 10}


class Pooled(nn.Module):
    """A foreign encoder: average-pooled pixels through one linear map, at a scale of its own."""

    image_size: int
    channels: int
    frame_stack: int

    def __init__(self, attributes=("image_size", "channels", "frame_stack"), features: int = 12):
        super().__init__()
        for name, value in zip(("image_size", "channels", "frame_stack"), (64, 3, 3)):
            if name in attributes:
                setattr(self, name, value)
        torch.manual_seed(0)
        self.linear = nn.Linear(9 * 8 * 8, features)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return 1000.0 * self.linear(nn.functional.avg_pool2d(x, 8).flatten(1))


class Bare(nn.Module):
    """The same without the contract's attributes."""

    def __init__(self):
        super().__init__()
        self.linear = nn.Linear(9 * 8 * 8, 12)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.linear(nn.functional.avg_pool2d(x, 8).flatten(1))


def scripted(module, path) -> str:
    torch.jit.save(torch.jit.script(module), str(path))
    return str(path)


@pytest.fixture
def store(tmp_path):
    return Store(f"sqlite:///{tmp_path}/runs.db")


def spec(tmp_path, encoder, **kw):
    return TransferSpec("dmc", encoder, task="run", seeds=(0,), distractors="none", overrides=TINY,
                        workspace=str(tmp_path), **kw)


def curve(store, run_id, key):
    return store.metric_series([run_id], key)[run_id]


def tarp_encoder(path) -> str:
    torch.manual_seed(3)
    return str(save_encoder(path, ConvEncoder(), method="atc", run_id=None))


def test_an_exported_encoder_transfers_row_for_row_as_the_encoder_it_came_from(store, tmp_path,
                                                                             one_thread):  # noqa: F811
    data = str(pretrain_squares(tmp_path))
    checkpoint = tarp_encoder(tmp_path / "atc.pt")
    exported = str(export_torchscript(checkpoint, tmp_path / "my-atc.pt"))
    assert is_external(exported) and not is_external(checkpoint)
    [native] = run(spec(tmp_path / "a", checkpoint, features_data=(data,)), store)
    [from_file] = run(spec(tmp_path / "b", exported, features_data=(data,)), store)
    for key in ("eval/return", "sac/critic_loss", "sac/actor_loss"):
        steps, values = curve(store, native.run_id, key)
        assert len(values) >= 3
        other_steps, other_values = curve(store, from_file.run_id, key)
        assert np.array_equal(steps, other_steps) and np.array_equal(values, other_values), key
    record = store.get_run(from_file.run_id)
    assert record.method == "my-atc"  # reports label it by the file's stem
    assert record.config["encoder.sha256"] == identity(exported)["encoder.sha256"]
    assert record.config["encoder.file"] == "my-atc.pt"
    [again] = run(spec(tmp_path / "b", exported, features_data=(data,), reuse=True), store)
    assert again.status == "reused" and again.run_id == from_file.run_id


def test_the_key_holds_the_files_checksum(store, tmp_path):
    data = str(pretrain_squares(tmp_path))
    path = scripted(Pooled(), tmp_path / "pooled.pt")
    before = keys(spec(tmp_path, path, features_data=(data,)), store)
    assert keys(spec(tmp_path, path, features_data=(data,)), store) == before
    moved = tmp_path / "elsewhere" / "renamed.pt"
    moved.parent.mkdir()
    moved.write_bytes(open(path, "rb").read())  # the same file under another path and name: the same encoder
    assert keys(spec(tmp_path, "file:" + str(moved), features_data=(data,)), store) == before
    changed = Pooled()
    with torch.no_grad():
        changed.linear.bias.add_(1.0)
    scripted(changed, path)  # the same name, other weights: another run
    assert keys(spec(tmp_path, path, features_data=(data,)), store) != before


def test_a_foreign_module_at_any_scale_transfers_probes_and_draws_saliency(store, tmp_path,
                                                                          one_thread):  # noqa: F811
    from tarp_core.runs.probe import ProbeSpec, run as probe
    from tarp_core.runs.saliency import SaliencySpec, run as saliency

    data = pretrain_squares(tmp_path)
    path = scripted(Pooled(), tmp_path / "pooled.pt")
    [outcome] = run(spec(tmp_path, path, features_data=(str(data),)), store)
    assert len(curve(store, outcome.run_id, "eval/return")[1]) >= 3
    assert np.isfinite(curve(store, outcome.run_id, "sac/critic_loss")[1]).all()
    probed = probe(ProbeSpec(path, "state", data=(str(data),), overrides={"steps": 30}, workspace=str(tmp_path)),
                   store)
    record = store.get_run(probed.run_id)
    assert record.method == "pooled" and record.config["encoder.file"] == "pooled.pt"
    drawn = saliency(SaliencySpec(path, data=(str(data),), frames=2, workspace=str(tmp_path)), store)
    assert drawn.result["mean_abs_grad"] > 0
    with pytest.raises(BadInput, match="--data"):
        probe(ProbeSpec(path, "state", overrides={"steps": 30}, workspace=str(tmp_path)), store)


def test_a_torchscript_encoder_finetunes_and_a_changed_file_does_not_resume(store, tmp_path,
                                                                           one_thread):  # noqa: F811
    from tarp_core.runs.transfer.representation import resolve_representation

    path = scripted(Pooled(), tmp_path / "pooled.pt")
    [outcome] = run(spec(tmp_path, path, finetune=True), store)
    config = store.get_run(outcome.run_id).config
    assert config["finetune"] is True and config["representation"] == "trained" and "features" not in config
    from tarp_core.encoders import load_weights

    weights = load_weights(store.get_run(outcome.run_id).checkpoint_path)["sac"]
    [trained] = [v for k, v in weights.items() if k.startswith("encoders.") and k.endswith("module.linear.weight")]
    assert not torch.equal(trained, Pooled().linear.weight)  # the critic's gradient moved the file's weights
    scripted(Pooled(features=8), path)
    with pytest.raises(BadInput, match="has changed since this run started"):
        resolve_representation(path, "dmc", True, store, config=config)


def test_a_module_without_the_contract_is_refused_in_one_line(store, tmp_path):
    lacking = scripted(Pooled(attributes=("image_size",)), tmp_path / "lacking.pt")
    with pytest.raises(BadInput, match="lacks the integer attributes channels, frame_stack"):
        load_external(lacking)
    bare = scripted(Bare(), tmp_path / "bare.pt")
    with pytest.raises(BadInput, match="image_size, channels, frame_stack"):
        load_external(bare)
    result = run_tarp(tmp_path, "transfer", "--env", "dmc", "--encoder", bare, timeout=120)
    assert result.returncode == 2, result.stderr
    assert "lacks the integer attributes image_size, channels, frame_stack" in result.stderr
    assert "Traceback" not in result.stderr and len(result.stderr.strip().splitlines()) == 1
    with pytest.raises(BadInput, match="not found"):
        load_external("file:" + str(tmp_path / "nothing.pt"))
    assert store.list_runs() == []


def test_a_file_for_other_frames_is_refused_before_any_run(store, tmp_path):
    from tarp_core.runs.transfer import check

    small = Pooled()
    small.image_size = 32
    path = scripted(small, tmp_path / "small.pt")  # a batch of 32x32 stacks fails its linear map
    with pytest.raises(BadInput, match="fails on a"):
        load_external(path)
    at_64 = scripted(Pooled(features=4), tmp_path / "at-64.pt")
    on_32 = TransferSpec("dmc", at_64, task="run", distractors="none", overrides={**TINY, "env.image_size": 32},
                         workspace=str(tmp_path))
    with pytest.raises(BadInput, match="expects 64x64 images"):
        check(on_32, store)


def test_loading_a_file_runs_no_python_pickle(tmp_path, monkeypatch):
    path = scripted(Pooled(), tmp_path / "pooled.pt")

    def refuse(*args, **kwargs):
        raise AssertionError("Python pickle was used")

    for name in ("load", "loads", "Unpickler"):
        monkeypatch.setattr(pickle, name, refuse)
    encoder = load_external(path)
    assert encoder.latent == 12 and encoder.spec["frame_stack"] == 3


def test_a_plugin_provides_an_encoder_by_name(store, tmp_path, monkeypatch):
    import sys

    module = ("import torch\nfrom torch import nn\n\n"
              "class Mean(nn.Module):\n"
              "    image_size, channels, frame_stack = 64, 3, 3\n\n"
              "    def __init__(self):\n        super().__init__()\n        self.linear = nn.Linear(9, 6)\n\n"
              "    def forward(self, x):\n        return self.linear(x.mean(dim=(2, 3)))\n\n"
              "def make():\n    return Mean()\n")
    site = install(tmp_path / "site", "tarp-mean-encoder", {"mean_encoder.py": module},
                   {"tarp.encoders": {"mean": "mean_encoder:make"}})
    monkeypatch.syspath_prepend(str(site))
    monkeypatch.setattr(sys, "path", [str(site)] + sys.path)
    from tarp_core.external_encoders import ENCODER_PLUGINS

    monkeypatch.setattr(ENCODER_PLUGINS, "_pending", None)  # discover the freshly installed distribution
    encoder = load_external("plugin:mean")
    assert encoder.latent == 6 and encoder.spec["architecture"] == "plugin:mean"
    assert identity("plugin:mean") == {"encoder.plugin": "mean", "encoder.version": "0.1.0"}
    first = load_external("plugin:mean")
    frames = torch.randint(0, 256, (2, 9, 64, 64), dtype=torch.uint8)
    with torch.no_grad():
        assert torch.equal(encoder(frames), first(frames))  # the factory's weights are drawn the same each time
    with pytest.raises(BadInput, match="installed: mean"):
        load_external("plugin:median")


def test_encoders_export_and_check_on_the_command_line(tmp_path):
    checkpoint = tarp_encoder(tmp_path / "atc.pt")
    out = tmp_path / "atc-ts.pt"
    result = run_tarp(tmp_path, "encoders", "export", checkpoint, "--torchscript", str(out), "--json", timeout=120)
    assert result.returncode == 0, result.stderr
    assert '"latent": 256' in result.stdout and out.is_file()
    again = run_tarp(tmp_path, "encoders", "export", checkpoint, "--torchscript", str(out), timeout=120)
    assert again.returncode == 2 and "--force" in again.stderr
    checked = run_tarp(tmp_path, "encoders", "check", str(out), timeout=120)
    assert checked.returncode == 0 and "keeps the contract" in checked.stdout
    refused = run_tarp(tmp_path, "encoders", "check", checkpoint, timeout=120)
    assert refused.returncode == 2 and "not a TorchScript file" in refused.stderr
    assert not (tmp_path / "runs.db").exists()  # a file's export opens no store


def test_a_recipe_transfers_and_probes_an_encoder_file_beside_its_own(tmp_path, monkeypatch,
                                                                       one_thread):  # noqa: F811
    from helpers import walker_recipe
    from tarp_core.recipes import load_recipe, plan, run_recipe
    from tarp_core.report.curves import collect_transfer_curves

    scripted(Pooled(), tmp_path / "pooled.pt")
    text = walker_recipe(["atc"], ["pretrained", "file:pooled.pt"]) + (
        '\n[probe]\nencoders = ["file:pooled.pt"]\ntargets = ["state"]\ndata = "expert"\n')
    (tmp_path / "mine.toml").write_text(text)
    recipe = load_recipe(str(tmp_path / "mine.toml"))
    jobs = {j.key: j for j in plan(recipe, "tiny")}
    transfer = [j for j in jobs.values() if j.stage == "transfer" and "pooled" in j.key]
    assert len(transfer) == 1 and transfer[0].needs["features_data"]  # standardised on the pretraining frames
    assert set(transfer[0].needs["features_data"]) == set(jobs["pretrain atc"].needs["files"])
    store = Store(f"sqlite:///{tmp_path}/runs.db")
    monkeypatch.chdir(tmp_path)
    result = run_recipe(recipe, "tiny", store, root=tmp_path)
    assert not result.failed, [(j.key, j.error) for j in result.failed]
    assert {g.label for g in collect_transfer_curves(store)} == {"atc", "pooled"}
    probes = store.list_runs(kind="probe")
    assert [r.method for r in probes] == ["pooled"]
    again = run_recipe(recipe, "tiny", store, root=tmp_path)  # every job found done by its key
    assert {j.status for j in again.jobs} == {"reused"}
    bad = walker_recipe(["atc"], ["file:pooled.pt"]).replace('[[pretrain]]\nmethods = ["atc"]\ndata = "expert"\n', "")
    (tmp_path / "bad.toml").write_text(bad)
    with pytest.raises(BadInput, match="features_data"):
        load_recipe(str(tmp_path / "bad.toml"))


def test_the_readme_example_runs_as_written_at_a_small_budget(tmp_path):
    """README "Evaluate your own encoder": its module and its commands, with budgets cut to seconds."""
    import re
    import subprocess
    import sys

    from helpers import REPO

    section = (REPO / "README.md").read_text().split("## Evaluate your own encoder", 1)[1].split("\n## ", 1)[0]
    module = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    commands = [line.split("#")[0].split() for line in re.search(r"```\n(python .*?)```", section, re.S).group(1)
                .strip().splitlines()]
    (tmp_path / "my_encoder.py").write_text(module)
    assert commands[0] == ["python", "my_encoder.py"]
    subprocess.run([sys.executable, "my_encoder.py"], cwd=tmp_path, check=True, timeout=120)
    small = {"collect": ["--max-steps", "30"],
             "transfer": ["--steps", "60", "--set", "sac.initial_steps=20", "--set", "sac.batch_size=8",
                          "--set", "sac.hidden=32", "--set", "eval_every=60", "--set", "eval_episodes=1",
                          "--set", "episode_steps=30", "--set", "eval_episode_steps=30"],
             "probe": ["--set", "steps=20"]}
    for command in commands[1:]:
        assert command[0] == "tarp", command
        args = command[1:]
        if args[0] == "collect":
            args = [a if a != "10" else "2" for a in args]  # 2 episodes a task
        if args[0] == "transfer":
            args = [a if a != "0,1,2" else "0" for a in args]
        done = run_tarp(tmp_path, *args, *small.get(args[0], []), timeout=600)
        assert done.returncode == 0, (args, done.stderr)
        if args[0] == "encoders":
            assert "gives 32 features" in done.stdout
    runs = Store(f"sqlite:///{tmp_path}/runs.db").list_runs(kind="transfer")
    assert [r.method for r in runs] == ["pooled"] and runs[0].config["features"] == "standardised"
    assert list((tmp_path / "reports").glob("*"))
