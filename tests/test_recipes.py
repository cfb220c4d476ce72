"""Recipes: every file plans at every scale, bad files are refused, and a run resumes what it stopped."""

from collections import Counter, defaultdict
from pathlib import Path

import pytest

from tarp_core.errors import BadInput
from tarp_core.objectives import OBJECTIVES
from tarp_core.recipes import SCALES, load_recipe, plan, recipe_names, run_recipe
from tarp_core.recipes.recipe import scale_abouts
from tarp_core.store import Store

from helpers import run_tarp

PAPER_RECIPES = {"transfer-dmc", "transfer-metaworld", "transfer-driving", "transfer-doom", "probing-dmc",
                 "imitation-dmc", "finetune-dmc", "finetune-metaworld", "finetune-driving", "finetune-doom",
                 "num-tasks-metaworld", "data-quality-dmc", "multi-source-dmc", "multi-source-driving"}


def test_the_issue_recipes_exist_and_plan_at_every_scale():
    assert PAPER_RECIPES <= set(recipe_names())
    for name in recipe_names():
        recipe = load_recipe(name)
        for scale in SCALES:
            jobs = plan(recipe, scale)
            keys = [j.key for j in jobs]
            assert len(keys) == len(set(keys)), f"{name}: duplicate jobs"
            stages = [j.stage for j in jobs]
            assert stages == sorted(stages, key=["expert", "collect", "pretrain", "transfer", "probe",
                                                 "saliency"].index)
            earlier = set()
            for job in jobs:  # every job needs only jobs planned before it
                assert all(k in earlier for keys in job.needs.values() for k in keys), job.key
                earlier.add(job.key)


def test_transfer_recipes_cover_every_method_and_baseline():
    methods = set(OBJECTIVES) - {"policy-bc"}
    jobs = plan(load_recipe("transfer-dmc"), "small")
    sources = {j.params["source"] for j in jobs if j.stage == "transfer"}
    assert sources == methods | {"scratch", "oracle", "policy-transfer"}
    assert Counter(j.params["seed"] for j in jobs if j.stage == "transfer") == {0: 12, 1: 12, 2: 12}
    doom = {j.params["source"] for j in plan(load_recipe("transfer-doom"), "small") if j.stage == "transfer"}
    assert doom == methods | {"scratch", "oracle", "policy-transfer"}  # PPO starts from a categorical BC policy
    metaworld = plan(load_recipe("transfer-metaworld"), "paper")
    assert len({j.params["task"] for j in metaworld if j.stage == "transfer"}) == 6
    small = [j for j in plan(load_recipe("transfer-metaworld"), "small") if j.stage == "transfer"]
    assert len({j.params["task"] for j in small}) == 2 and {j.params["overrides"]["steps"] for j in small} == {20000}
    assert len({j.params["task"] for j in plan(load_recipe("transfer-metaworld"), "tiny") if j.stage == "transfer"}) == 1


def test_num_tasks_holds_the_total_data_constant():
    jobs = plan(load_recipe("num-tasks-metaworld"), "small")
    total = defaultdict(int)
    for job in jobs:
        if job.stage == "pretrain":
            files = job.needs["files"]
            by_key = {j.key: j for j in jobs}
            total[job.tags["data"]] = (len(files), sum(by_key[k].params["episodes"] for k in files))
    assert sorted(total) == ["15 tasks", "3 tasks", "6 tasks", "9 tasks"]
    assert {n for n, _ in total.values()} == {3, 6, 9, 15}
    assert {episodes for _, episodes in total.values()} == {90}


def test_data_quality_and_multi_source_variants():
    jobs = plan(load_recipe("data-quality-dmc"), "tiny")
    assert {j.params["policy"] for j in jobs if j.stage == "collect"} == {"expert", "partial", "random"}
    assert [j.stage for j in jobs][0] == "expert"  # the partially trained experts come first
    variants = {(j.params["source"], j.tags.get("data")) for j in jobs if j.stage == "transfer"}
    assert ("tarp-cql", "random") in variants and ("tarp-bc", "partially trained") in variants
    multi = plan(load_recipe("multi-source-dmc"), "tiny")
    pretrain = {j.params["method"]: j for j in multi if j.stage == "pretrain"}
    collects = {j.key: j.params for j in multi if j.stage == "collect"}
    mixed = {(collects[k]["task"], collects[k]["supervision"]) for k in pretrain["tarp-v+bc"].needs["files"]}
    assert mixed == {("stand", "rewards"), ("walk", "demonstrations"), ("walk_back", "demonstrations")}
    assert {collects[k]["task"] for k in pretrain["tarp-bc"].needs["files"]} == {"walk", "walk_back"}


def test_the_medium_scale_and_the_walker_study():
    jobs = plan(load_recipe("walker-study"), "medium")
    transfers = [j for j in jobs if j.stage == "transfer"]
    seeds = defaultdict(set)
    for job in transfers:
        seeds[job.params["source"]].add(job.params["seed"])
    trained = {"scratch", "policy-transfer"}  # train their encoder: fewer seeds
    assert {s: len(v) for s, v in seeds.items() if s in trained} == {"scratch": 3, "policy-transfer": 3}
    assert all(len(v) == 5 for s, v in seeds.items() if s not in trained) and "oracle" in seeds
    assert {j.params["overrides"]["steps"] for j in transfers} == {200000}
    assert {(j.params["overrides"]["eval_every"], j.params["overrides"]["eval_episodes"]) for j in transfers} == \
        {(10000, 10)}
    # encoders named one by one keep their place; "pretrained" stands for the ones not named
    order = list(dict.fromkeys(j.params["source"] for j in transfers))
    assert order[:4] == ["oracle", "tarp-bc", "scratch", "atc"] and order[-1] == "policy-transfer"
    assert sorted(order[4:-1]) == sorted(["tarp-v", "tarp-cql", "tarp-bisim", "vae", "pred-o", "pred-r+o"])
    probes = [j for j in jobs if j.stage == "probe"]
    assert len(probes) == 9 * 2 * 3 and {j.params["seed"] for j in probes} == {0, 1, 2}
    assert len({j.key for j in probes}) == len(probes)
    pretrain = {j.params["method"]: j.params["steps"] for j in jobs if j.stage == "pretrain"}
    assert pretrain["tarp-bc"] == 20000 and pretrain["pred-o"] == 5000 and "policy-bc" in pretrain


def test_the_recipe_files_beside_the_studies_plan_at_every_scale():
    """docs/studies/*.toml reproduce results.md's figures; they must stay runnable as the code moves."""
    files = sorted((Path(__file__).resolve().parents[1] / "docs" / "studies").glob("*.toml"))
    assert len(files) >= 3
    for path in files:
        recipe = load_recipe(str(path))
        for scale in SCALES:
            assert any(j.stage == "transfer" for j in plan(recipe, scale)), (path.name, scale)


def test_a_distractor_ladder_repeats_the_recipe_at_each_level():
    jobs = plan(load_recipe("distractors-dmc"), "small")
    levels = ("images@easy", "images@hard")
    for stage in ("collect", "pretrain", "transfer"):
        staged = [j for j in jobs if j.stage == stage]
        assert {j.tags["distractors"] for j in staged} == set(levels)
        assert len({j.key for j in staged}) == len(staged)  # no two levels share a job
    transfers = [j for j in jobs if j.stage == "transfer"]
    assert {(j.params["source"], j.params["distractors"]) for j in transfers} == {
        (source, level) for source in ("tarp-bc", "atc", "scratch") for level in levels}
    assert {j.params["seed"] for j in transfers} == {0, 1}
    collects = {j.key: j for j in jobs if j.stage == "collect"}
    for job in (j for j in jobs if j.stage == "pretrain"):  # each level's encoders learn from its own data
        assert {collects[k].params["distractors"] for k in job.needs["files"]} == {job.tags["distractors"]}
    default = plan(load_recipe("transfer-dmc"), "tiny")  # one level: no axis, the keys as before
    assert not any("distractors" in j.tags for j in default)
    assert "collect dmc stand expert 2 episodes rewards" in {j.key for j in default}
    assert {j.params["distractors"] for j in default if j.stage == "transfer"} == {"images"}


@pytest.mark.parametrize("text, message", [
    ('description = "x"\nfigure = "y"\nsuite = "dmc"\nplot = "transfer"\nbogus = 1\n', "unknown entries bogus"),
    ('description = "x"\nfigure = "y"\nsuite = "dmc"\nplot = "transfer"\n[[data]]\nname = "e"\n'
     '[[pretrain]]\nmethods = ["tarp-xx"]\ndata = "e"\n', "unknown method 'tarp-xx'"),
    ('description = "x"\nfigure = "y"\nsuite = "dmc"\nplot = "transfer"\n[[data]]\nname = "e"\n'
     '[[pretrain]]\nmethods = ["atc"]\ndata = "nope"\n', "data group 'nope'; defined: e"),
    ('description = "x"\nfigure = "y"\nsuite = "dmc"\nplot = "transfer"\n[scales.tiny]\nspeed = 2\n',
     "unknown budget 'speed'"),
    ('description = "x"\nsuite = "dmc"\nplot = "transfer"\n', "needs a text entry 'figure'"),
    ('description = "x\n', "is not valid TOML"),
    ('description = "x"\nfigure = "y"\nsuite = "dmc"\nplot = "bars"\n', "unknown recipe bad: plot 'bars'"),
    ('description = "x"\nfigure = "y"\nsuite = "dmc"\nplot = "probe"\n[[data]]\nname = "e"\n'
     '[probe]\nencoders = ["oracle"]\ndata = "e"\n', r"\[probe\] encoder 'oracle'"),
    ('description = "x"\nfigure = "y"\nsuite = "dmc"\nplot = "transfer"\n[[data]]\nname = "e"\n'
     '[[pretrain]]\nmethods = ["atc"]\ndata = "e"\n[transfer]\nencoders = ["tarp-bc"]\n',
     r"\[transfer\] encoder 'tarp-bc'.*atc"),
    ('description = "x"\nfigure = "y"\nsuite = "dmc"\nplot = "transfer"\ndistractors = ["images@tough"]\n',
     r"recipe bad: distractors: .*tough"),
    ('description = "x"\nfigure = "y"\nsuite = "dmc"\nplot = "transfer"\ndistractors = ["none", "none"]\n',
     "each level once"),
    ('description = "x"\nfigure = "y"\nsuite = "dmc"\nplot = "transfer"\ndistractors = 3\n',
     "distractors must be a distractor spec or a list"),
])
def test_bad_recipe_files_are_refused(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(BadInput, match=message):
        load_recipe(str(path))


def test_cli_refuses_an_unknown_recipe_and_scale(tmp_path):
    def tarp(*args):
        return run_tarp(tmp_path, *args)
    bad = tarp("experiment", "run", "no-such-recipe", "--scale", "tiny")
    assert bad.returncode == 2 and "unknown recipe 'no-such-recipe'" in bad.stderr and "transfer-dmc" in bad.stderr
    assert "Traceback" not in bad.stderr
    scale = tarp("experiment", "show", "transfer-dmc", "--scale", "huge")
    assert scale.returncode == 2 and "unknown scale 'huge'" in scale.stderr
    listed = tarp("experiment", "list", "--json")
    assert listed.returncode == 0 and '"probing-dmc"' in listed.stdout
    helped = tarp("experiment", "run", "--help")  # every scale of scales.toml, with what it is for
    assert helped.returncode == 0
    text = " ".join(helped.stdout.replace("│", " ").split())
    assert SCALES == ("tiny", "small", "medium", "paper")
    for name, about in scale_abouts().items():
        assert about and f"{name} ({about})" in text, name


class _StopAtFirstTransfer(Exception):
    pass


def test_an_interrupted_recipe_resumes_and_reuses_completed_runs(tmp_path):
    store = Store(f"sqlite:///{tmp_path}/runs.db")
    recipe = load_recipe("multi-source-dmc")

    def interrupt(phase, done, total=None, **fields):
        if phase.startswith("transfer tarp-v "):
            raise KeyboardInterrupt  # as Ctrl-C in the middle of the second transfer

    with pytest.raises(KeyboardInterrupt):
        run_recipe(recipe, "tiny", store, root=tmp_path, progress=interrupt)
    before = store.list_runs()
    # one comparison at a time (runner._priorities): each pretraining just before its own transfers
    assert [r.kind for r in before if r.kind in ("pretrain", "transfer")] == ["pretrain", "transfer"] * 2
    assert [r.status for r in before if r.kind == "transfer"] == ["completed", "interrupted"]

    with pytest.raises(BadInput, match="--threads must be >= 1"):
        run_recipe(recipe, "tiny", store, root=tmp_path, threads=0)
    # Resumed with another torch thread count: the thread count does not make a run different.
    result = run_recipe(recipe, "tiny", store, root=tmp_path, threads=1)
    statuses = {j.key: j.status for j in result.jobs}
    assert statuses["transfer tarp-v+bc [mixed] run seed 0"] == "reused"
    assert statuses["transfer tarp-v [rewards: stand] run seed 0"] == "done"
    assert all(s == "reused" for k, s in statuses.items() if k.startswith("collect"))
    assert Counter(s for k, s in statuses.items() if k.startswith("pretrain")) == {"reused": 2, "done": 1}
    after = store.list_runs()
    assert Counter(r.kind for r in after)["pretrain"] == 3  # nothing pretrained twice
    assert sum(r.kind == "transfer" and r.status == "completed" for r in after) == 4
    # Every run the recipe made or reused is tagged with it and with its variant.
    tagged = store.tagged_runs("recipe", "multi-source-dmc")
    assert {r.id for r in after if r.kind in ("pretrain", "transfer") and r.status == "completed"} <= set(tagged)
    mixed = [j for j in result.jobs if j.key == "transfer tarp-v+bc [mixed] run seed 0"][0]
    assert store.run_tags(mixed.run_id)["multi-source-dmc/data"] == ["mixed"]
