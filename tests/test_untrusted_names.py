"""Names that come from a file become safe file names, and nothing is written outside its folder (issue 35,
item 2): a crafted Minari metadata.json, a task or a checkpoint's method name cannot steer a write."""

import json

import pytest

from tarp_core.data.datasets import dataset_path, policy_name
from tarp_core.errors import BadInput
from tarp_core.paths import inside, safe_name

from helpers import run_tarp


@pytest.mark.parametrize("name, safe", [("walk_back", "walk_back"), ("noisy0.3", "noisy0.3"),
                                        ("gym:CartPole-v1", "gym:CartPole-v1"), ("../../../X", "-..-..-X"),
                                        ("/etc/passwd", "-etc-passwd"), ("..", "_"), (".hidden", "hidden"),
                                        ("a b;rm -rf", "a-b-rm--rf"), ("", "_")])
def test_safe_names_keep_tarps_own_names_and_lose_every_separator(name, safe):
    assert safe_name(name) == safe and "/" not in safe_name(name)


def test_a_dataset_path_stays_in_its_folder(tmp_path):
    assert dataset_path(tmp_path, "dmc", "walk", "noisy:0.3") == tmp_path / "dmc" / "walk-noisy0.3.h5"
    crafted = dataset_path(tmp_path, "dmc", "../../../../x", "/../../../../X")
    assert crafted.parent == tmp_path / "dmc" and crafted.resolve().is_relative_to(tmp_path)
    assert policy_name("checkpoint:/a/b/../../evil.pt") == "checkpoint-evil"
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "link").symlink_to("/tmp")
    with pytest.raises(BadInput, match="lies outside"):
        inside(tmp_path / "out", tmp_path / "out" / "link" / "x.h5")  # a link out of the folder


def test_a_minari_import_with_a_crafted_policy_writes_inside_datasets(tmp_path, monkeypatch):
    pytest.importorskip("minari")
    from test_minari import write_file

    root = tmp_path / "minari"
    first = write_file(tmp_path / "walk.h5")
    done = run_tarp(tmp_path, "datasets", "export", str(first), "--minari", str(root), "--id", "lab/walker/walk-v0")
    assert done.returncode == 0, done.stderr
    meta_path = root / "lab/walker/walk-v0/data/metadata.json"
    meta = json.loads(meta_path.read_text())
    meta["tarp"]["policy"] = "/../../../../X"
    meta["tarp"]["task"] = "walk"
    meta_path.write_text(json.dumps(meta))
    work = tmp_path / "a" / "b" / "c" / "d"
    work.mkdir(parents=True)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    imported = run_tarp(work, "datasets", "import", "lab/walker/walk-v0", "--json")
    assert imported.returncode == 0, imported.stderr
    path = json.loads(imported.stdout)["path"]
    assert (work / path).resolve().is_relative_to(work / "datasets"), path
    assert not list(tmp_path.glob("**/X.h5")) and not (tmp_path / "X.h5").exists()
