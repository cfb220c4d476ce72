"""Plug-ins (entry points tarp.objectives and tarp.suites): the README's example installed, end to end.

A plug-in is "installed" the way importlib.metadata finds any distribution: its module and a
`<name>.dist-info/` folder (METADATA, entry_points.txt) in a folder on PYTHONPATH, here under
tmp_path for the CLI's subprocesses only. No network, and the venv is not touched.
"""

import json
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

from helpers import REPO, run_tarp
from tarp_core.store import Store


def readme_plugin():
    """(pyproject.toml text, module text) of the README's "Extending tarp" example."""
    readme = (REPO / "README.md").read_text()
    section = readme.split("## Extending tarp", 1)[1].split("\n## ", 1)[0]
    toml = re.search(r"```toml\n(.*?)```", section, re.S).group(1)
    module = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    return toml, module


def install(site: Path, name: str, modules: dict, entry_points: dict) -> Path:
    """Write `modules` ({file name: text}) and a dist-info for distribution `name` declaring
    `entry_points` ({group: {name: "module:attr"}}) into `site`; returns `site`."""
    site.mkdir(parents=True, exist_ok=True)
    for file, text in modules.items():
        (site / file).write_text(text)
    info = site / f"{name.replace('-', '_')}-0.1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 0.1.0\n")
    (info / "entry_points.txt").write_text("".join(
        f"[{group}]\n" + "".join(f"{k} = {v}\n" for k, v in eps.items()) + "\n" for group, eps in entry_points.items()))
    return site


@pytest.fixture
def swing(tmp_path, monkeypatch):
    """The README's plug-in installed for the CLI subprocesses of this test."""
    toml, module = readme_plugin()
    project = tomllib.loads(toml)["project"]
    [module_name] = tomllib.loads(toml)["tool"]["setuptools"]["py-modules"]
    site = install(tmp_path / "site", project["name"], {f"{module_name}.py": module}, project["entry-points"])
    monkeypatch.setenv("PYTHONPATH", str(site))
    return tmp_path


def test_readme_plugin_collect_pretrain_transfer(swing):
    help_text = run_tarp(swing, "pretrain", "--method", "act-mse", "--env", "swing", "--help")
    assert help_text.returncode == 0, help_text.stderr
    assert "Hyperparameters of act-mse on swing" in help_text.stdout
    assert "act.weight = 2.0" in help_text.stdout and "augment.shift = 0" in help_text.stdout
    on_dmc = run_tarp(swing, "pretrain", "--method", "act-mse", "--help")
    assert "act.weight = 1.0" in on_dmc.stdout
    listed = run_tarp(swing, "pretrain", "--help")
    assert re.search(r"Methods: .*act-mse", listed.stdout) and "tarp-bc" in listed.stdout

    done = run_tarp(swing, "collect", "--env", "swing", "--policy", "random", "--episodes", "2", "--max-steps", "30",
                    "--json")
    assert done.returncode == 0, done.stderr
    [collected] = json.loads(done.stdout)
    assert collected["path"].endswith(".h5") and "Pendulum-v1" in collected["path"]
    done = run_tarp(swing, "pretrain", "--env", "swing", "--method", "act-mse", "--data", collected["path"],
                    "--steps", "4", "--set", "batch_size=8", "--json")
    assert done.returncode == 0, done.stderr
    pretrained = json.loads(done.stdout)
    assert (pretrained["method"], pretrained["suite"]) == ("act-mse", "swing")
    run = Store(f"sqlite:///{swing / 'runs.db'}").get_run(pretrained["run_id"])
    assert run.method == "act-mse" and run.config["act.weight"] == 2.0  # the suite's value, recorded

    done = run_tarp(swing, "transfer", "--env", "swing", "--task", "MountainCarContinuous-v0", "--encoder",
                    str(pretrained["run_id"]), "--steps", "60", "--set", "sac.initial_steps=20",
                    "--set", "sac.batch_size=8", "--set", "sac.hidden=32", "--set", "eval_every=60",
                    "--set", "eval_episodes=1", "--set", "episode_steps=30", "--set", "eval_episode_steps=30",
                    "--json")
    assert done.returncode == 0, done.stderr
    [transferred] = json.loads(done.stdout)
    assert np.isfinite(transferred["final_return"])


BROKEN = "import missing_dependency_of_tarp_broken  # noqa: F401\n"


@pytest.mark.parametrize("group, name, message", [
    ("tarp.objectives", "broken", "failed to load: ModuleNotFoundError: No module named 'missing_dependency_of_tarp_broken'"),
    ("tarp.objectives", "tarp-bc", "declares 'tarp-bc', which is a built-in"),
    ("tarp.suites", "dmc", "declares 'dmc', which is a built-in"),
])
def test_a_broken_plugin_is_one_line_exit_1(tmp_path, monkeypatch, group, name, message):
    """An installation fault, not a bad value typed: `failed: ...`, exit 1, no traceback."""
    site = install(tmp_path / "site", "tarp-broken", {"tarp_broken.py": BROKEN}, {group: {name: "tarp_broken:Thing"}})
    monkeypatch.setenv("PYTHONPATH", str(site))
    args = (["collect", "--env", name, "--policy", "random", "--episodes", "1"] if group == "tarp.suites"
            else ["pretrain", "--method", name, "--help"])
    done = run_tarp(tmp_path, *args)
    assert done.returncode == 1 and "Traceback" not in done.stderr, done.stderr
    [line] = done.stderr.strip().splitlines()
    assert line.startswith("failed: plug-in tarp-broken (entry point ") and message in line, line
    if name == "broken":  # a plug-in that fails to import stops only the commands that use it
        fine = run_tarp(tmp_path, "pretrain", "--method", "tarp-bc", "--help")
        assert fine.returncode == 0 and "bc.sequence = 1" in fine.stdout, fine.stderr


def test_readme_typed_hyperparameters_declare_the_same_keys_as_the_plain_ones():
    """The README's typed variant of the plug-in's hyperparameters: an Args dataclass in place of the plain
    defaults declares the same keys and defaults, and ranges and reads them typed."""
    import dataclasses
    import typing

    from tarp_core import hyperparameters
    from tarp_core.errors import BadInput
    from tarp_core.objectives import Objective
    from tarp_core.objectives.base import ObjectiveArgs

    readme = (REPO / "README.md").read_text()
    section = readme.split("## Extending tarp", 1)[1].split("\n## ", 1)[0]
    plain_module, typed = re.findall(r"```python\n(.*?)```", section, re.S)[:2]
    plain = {}
    exec(compile(plain_module, "tarp_swing.py", "exec"), plain)
    namespace = {"dataclass": dataclasses.dataclass, "ClassVar": typing.ClassVar, "ObjectiveArgs": ObjectiveArgs,
                 "Objective": Objective, "declare": hyperparameters.declare, "rate": hyperparameters.rate}
    exec(compile(typed, "README typed", "exec"), namespace)
    typed_class, plain_class = namespace["ActMSE"], plain["ActMSE"]
    assert typed_class.defaults == plain_class.defaults
    assert namespace["ActArgs"].of({"act.weight": 3}).weight == 3.0
    with pytest.raises(BadInput, match="hyperparameter act.weight must be > 0, got 0"):
        typed_class.hyperparameter_table()["act.weight"].check("act.weight", 0)
