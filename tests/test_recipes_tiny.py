"""Every recipe end to end at the tiny scale, in one store (later recipes reuse earlier runs, as a user's
store would), and the report reads back what each wrote."""

import json

import pytest
import torch
from PIL import Image
from typer.testing import CliRunner

from tarp_cli.main import app
from tarp_core.recipes import load_recipe, plan, recipe_names, run_recipe
from tarp_core.store import Store

# Order: recipes that share runs follow the one that makes them.
ORDER = ["transfer-dmc", "distractors-dmc", "finetune-dmc", "probing-dmc", "walker-study", "walker-study-v2",
         "imitation-dmc", "data-quality-dmc",
         "multi-source-dmc",
         "transfer-driving", "finetune-driving", "multi-source-driving", "transfer-doom", "finetune-doom",
         "doom-study",
         "transfer-metaworld", "finetune-metaworld", "num-tasks-metaworld"]


def test_the_order_names_every_recipe():
    assert sorted(ORDER) == recipe_names()


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    root = tmp_path_factory.mktemp("study")
    torch.set_num_threads(1)
    return root, Store(f"sqlite:///{root}/runs.db")


# The slowest at tiny scale (metaworld's many tasks, 55 s and 90 s on CI): run with -m slow, as `make test-slow`.
SLOW = {"finetune-metaworld", "num-tasks-metaworld"}


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in SLOW else n for n in ORDER])
def test_recipe_runs_at_tiny_scale_and_the_report_reads_it(study, name, monkeypatch):
    root, store = study
    monkeypatch.chdir(root)
    recipe = load_recipe(name)
    result = run_recipe(recipe, "tiny", store, root=root, workers=2 if name == "data-quality-dmc" else 1)
    assert not result.failed, [(j.key, j.error) for j in result.failed]
    jobs = plan(recipe, "tiny")
    assert [j.key for j in result.jobs] == [j.key for j in jobs]
    tagged = set(store.tagged_runs("recipe", name))
    made = {j.run_id for j in result.jobs if j.run_id is not None}
    assert made and made <= tagged
    for job, outcome in zip(jobs, result.jobs):
        if outcome.run_id is not None:
            run = store.get_run(outcome.run_id)
            assert run.status == "completed" and run.kind == (job.stage if job.stage != "saliency" else run.kind)
            tags = store.run_tags(run.id)
            for axis, value in job.tags.items():
                assert value in tags[f"{name}/{axis}"]

    # The recipe's own figure and table, read back from the store.
    out = root / "reports" / name
    report = CliRunner().invoke(app, ["--db", store.url, "report", "--recipe", name, "--plot", recipe.plot,
                                      "--out", str(out), "--json"])
    assert report.exit_code == 0, report.output
    payload = json.loads(report.stdout)
    assert payload["plots"], f"{name} drew no figure"
    for png in payload["plots"]:
        with Image.open(png) as image:
            assert image.size[0] > 100 and len(image.getcolors(1 << 20) or ()) > 20
    reported = {rid for row in payload["rows"] for rid in row.get("run_ids", [])}
    stage = "probe" if recipe.plot == "probe" else "transfer"
    wanted = {j.run_id for j, planned in zip(result.jobs, jobs) if planned.stage == stage}
    assert wanted and wanted <= reported, wanted - reported
    labels = {row["method"] for row in payload["rows"]}
    if recipe.compare == "data":  # the figure splits methods by their pretraining data
        variants = {t for j in jobs if j.stage == "transfer" for t in [j.tags.get("data")] if t}
        assert all(any(label.endswith(f"[{v}]") for label in labels) for v in variants), labels
    if name == "walker-study-v2":  # both features protocols, the raw runs labelled as such
        assert {"tarp-bc", "tarp-bc (raw)", "pred-o", "pred-o (raw)", "scratch"} <= labels, labels
    if name == "distractors-dmc":  # each method once per level, the level in its label
        assert {f"{m} [{level}]" for m in ("tarp-bc", "atc", "scratch") for level in ("easy", "hard")} <= labels, labels
    if recipe.compare == "finetune":
        assert any(label.endswith("(finetuned)") for label in labels), labels
