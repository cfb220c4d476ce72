"""A recipe: the runs one of the paper's figures needs, read from a TOML file (see README.md here).

`load_recipe(name)` reads and checks `<name>.toml`; `plan(recipe, scale)` turns it into `Job`s in the
order they must run (partial experts, collections, pretraining, transfers, probes, saliency maps).
A job names what it needs from earlier jobs (`needs`: job keys); the runner fills those in.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Mapping, Optional, Tuple

from tarp_core.encoder_sources import BASELINES, ORACLE, POLICY_TRANSFER, SCRATCH, finetunes, is_frozen, trains_encoder
from tarp_core.errors import BadInput, unknown

RECIPES_DIR = Path(__file__).resolve().parent
SCALES_FILE = RECIPES_DIR / "scales.toml"
ABOUT = "about"  # a scale's line for --help in scales.toml, not a budget
STAGES = ("expert", "collect", "pretrain", "transfer", "probe", "saliency")  # the order jobs run in
# Encoders from outside tarp (tarp_core.external_encoders' FILE_PREFIX, PLUGIN_PREFIX; not imported here:
# it imports torch, and reading a recipe does not need it): file:PATH under the root, plugin:NAME
EXTERNAL = ("file:", "plugin:")
ALGOS = ("sac", "sqil")
PLOTS = ("transfer", "finetune", "probe", "num-tasks", "data-quality", "multi-source")  # tarp report --plot
COMPARED = ("data", "finetune")  # variant axes a figure can compare
TOP_KEYS = {"description", "figure", "suite", "plot", "compare", "scales", "distractors", "data", "pretrain",
            "transfer", "probe", "saliency"}
DEFAULT_DISTRACTORS = "images"


@dataclass(frozen=True)
class Job:
    """One run to make. `params` are the run function's arguments; `needs` maps a parameter to the keys
    of the earlier jobs whose outputs it takes; `tags` label the run (variant of the study)."""

    stage: str
    key: str
    params: Mapping
    needs: Mapping[str, Tuple[str, ...]] = field(default_factory=dict)
    tags: Mapping[str, str] = field(default_factory=dict)


@dataclass
class Recipe:
    name: str
    description: str
    figure: str
    suite: str
    plot: str
    compare: Optional[str]
    raw: Dict

    def scale(self, scale: str) -> Dict:
        """The budgets of one scale: scales.toml's, then this recipe's own overrides."""
        if scale not in SCALES:
            raise unknown("scale", scale, SCALES)
        values = {k: v for k, v in _read_toml(SCALES_FILE)[scale].items() if k != ABOUT}
        values["name"] = scale
        for key, value in self.raw.get("scales", {}).get(scale, {}).items():
            if key not in values:
                raise BadInput(f"recipe {self.name}: [scales.{scale}] sets unknown budget {key!r}; "
                               f"known: {', '.join(sorted(values))}")
            values[key] = {**values[key], **value} if isinstance(values[key], dict) else value
        return values


def scale_abouts() -> Dict[str, str]:
    """Each scale (in scales.toml's order, smallest first) and what it is for."""
    return {name: str(budget.get(ABOUT, "")) for name, budget in _read_toml(SCALES_FILE).items()}


def recipe_names() -> List[str]:
    return sorted(p.stem for p in RECIPES_DIR.glob("*.toml") if p.stem != "scales")


def recipe_tag(name_or_path: str) -> str:
    """The name a recipe's runs are tagged with: a file's stem (docs/studies/x.toml -> x), else the name."""
    path = Path(name_or_path)
    return path.stem if path.suffix == ".toml" else name_or_path


def load_recipe(name_or_path: str) -> Recipe:
    """A recipe by name (one of recipe_names()) or by the path of a .toml file; checked."""
    path = Path(name_or_path)
    if path.suffix != ".toml":
        if name_or_path not in recipe_names():
            raise unknown("recipe", name_or_path, recipe_names())
        path = RECIPES_DIR / f"{name_or_path}.toml"
    elif not path.is_file():
        raise BadInput(f"no recipe file {path}")
    raw = _read_toml(path)
    name = recipe_tag(str(path))
    extra = set(raw) - TOP_KEYS
    if extra:
        raise BadInput(f"recipe {name}: unknown entries {', '.join(sorted(extra))}; known: {', '.join(sorted(TOP_KEYS))}")
    for key in ("description", "figure", "suite", "plot"):
        if not isinstance(raw.get(key), str):
            raise BadInput(f"recipe {name}: needs a text entry {key!r}")
    if raw["plot"] not in PLOTS:
        raise unknown(f"recipe {name}: plot", raw["plot"], PLOTS)
    if raw.get("compare") not in (None,) + COMPARED:
        raise unknown(f"recipe {name}: compare", raw.get("compare"), COMPARED)
    _check_shape(name, raw)
    recipe = Recipe(name, raw["description"], raw["figure"], raw["suite"], raw["plot"], raw.get("compare"), raw)
    plan(recipe, "tiny")  # every reference resolves, every method and task exists
    return recipe


# The entries of each table of a recipe and the TOML types they take (see README.md here).
_TEXT, _LIST, _TABLE, _NUMBER, _FLAG = (str,), (list,), (dict,), (int,), (bool,)
_ENTRIES = {
    "data": {"name": _TEXT, "label": _TEXT, "tasks": _TEXT + _LIST, "policy": _TEXT, "supervision": _TEXT + _TABLE,
             "episodes": _NUMBER, "total_episodes": _FLAG},
    "pretrain": {"methods": _TEXT + _LIST, "data": _TEXT + _LIST, "label": _TEXT, "set": _TABLE},
    "transfer": {"encoders": _LIST, "tasks": _TEXT + _LIST, "finetune": _LIST, "algo": _TEXT, "demos": _TEXT,
                 "features": _TEXT + _LIST, "features_data": _TEXT + _LIST, "set": _TABLE},
    "probe": {"encoders": _LIST, "targets": _LIST, "data": _TEXT},
    "saliency": {"encoders": _LIST, "data": _TEXT},
}
_LISTS_OF_TABLES = ("data", "pretrain")  # [[data]], [[pretrain]]
_TYPE_NAMES = {str: "text", list: "a list", dict: "a table", int: "a whole number", bool: "true or false"}


def _check_shape(name: str, raw: Dict) -> None:
    """Every table of the recipe has only known entries, each of its type: a misspelt key (`polcy`) or a
    `[data]` table where `[[data]]` belongs is refused in one line, naming the closest known key."""
    import difflib

    for section, entries in _ENTRIES.items():
        if section not in raw:
            continue
        value = raw[section]
        many = section in _LISTS_OF_TABLES
        if many and not (isinstance(value, list) and all(isinstance(v, dict) for v in value)):
            raise BadInput(f"recipe {name}: {section} must be a list of tables, written [[{section}]]")
        if not many and not isinstance(value, dict):
            raise BadInput(f"recipe {name}: {section} must be a table, written [{section}]")
        where = f"[[{section}]]" if many else f"[{section}]"
        for table in value if many else [value]:
            for key, item in table.items():
                if key not in entries:
                    close = difflib.get_close_matches(key, list(entries), n=1)
                    hint = f"; did you mean {close[0]!r}?" if close else ""
                    raise BadInput(f"recipe {name}: {where} has no entry {key!r}{hint} (known: {', '.join(entries)})")
                types = entries[key]
                if not isinstance(item, types) or (isinstance(item, bool) and bool not in types):
                    expected = " or ".join(_TYPE_NAMES[t] for t in types)
                    raise BadInput(f"recipe {name}: {where} {key} must be {expected}, got {item!r}")


def _read_toml(path: Path) -> Dict:
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise BadInput(f"recipe file {path} is not valid TOML: {err}") from None


SCALES = tuple(scale_abouts())


# ---- planning ------------------------------------------------------------------------------------

def plan(recipe: Recipe, scale: str) -> List[Job]:
    """The jobs of `recipe` at `scale`. A recipe's `distractors` (one spec or a list: `images@hard`, ...)
    is what its collections and transfers see; a list repeats the whole recipe at each level, its jobs
    tagged with the level (`distractors` axis)."""
    from tarp_core.envs import get_suite

    suite = get_suite(recipe.suite)
    budget = recipe.scale(scale)
    levels = _distractor_levels(recipe)
    jobs: List[Job] = []
    for level in levels:
        tags = {"distractors": level} if len(levels) > 1 else {}
        data = _data_groups(recipe, suite, budget, level, tags)
        for group in data.values():
            jobs.extend(group["jobs"])
        encoders = _pretrain_jobs(recipe, suite, budget, data, jobs, tags)
        _transfer_jobs(recipe, suite, budget, data, encoders, jobs, level, tags)
        _analysis_jobs(recipe, budget, data, encoders, jobs, tags)
    order = {stage: i for i, stage in enumerate(STAGES)}
    unique = {}
    for job in jobs:  # two data groups may hold the same collection: it runs once
        unique.setdefault(job.key, job)
    return sorted(unique.values(), key=lambda job: order[job.stage])  # stable within a stage


def _distractor_levels(recipe: Recipe) -> List[str]:
    from tarp_core.envs.distractors import DistractorSpec

    levels = recipe.raw.get("distractors", DEFAULT_DISTRACTORS)
    levels = [levels] if isinstance(levels, str) else levels
    if not isinstance(levels, list) or not levels or not all(isinstance(v, str) for v in levels):
        raise BadInput(f"recipe {recipe.name}: distractors must be a distractor spec or a list of them, "
                       f"e.g. \"images@hard\"")
    if len(set(levels)) != len(levels):
        raise BadInput(f"recipe {recipe.name}: distractors lists {', '.join(levels)}: each level once")
    for level in levels:
        try:
            DistractorSpec.parse(level)
        except BadInput as err:
            raise BadInput(f"recipe {recipe.name}: distractors: {err}") from None
    return levels


def _tasks(suite, spec) -> List[str]:
    if spec in ("pretrain", None):
        return list(suite.pretrain_tasks)
    if spec == "target":
        return list(suite.target_tasks)
    if isinstance(spec, str):
        spec = [spec]
    return [suite.check_task(t) for t in spec]


def _data_groups(recipe: Recipe, suite, budget: Dict, distractors: str, level_tags: Mapping[str, str]) -> Dict[str, Dict]:
    """name -> {"label", "tasks", "jobs" (collect and partial-expert jobs), "keys" (collect job keys)}."""
    groups: Dict[str, Dict] = {}
    for entry in recipe.raw.get("data", []):
        name = entry.get("name", "expert")
        where = f"recipe {recipe.name}: data group {name!r}"
        if name in groups:
            raise BadInput(f"{where} is defined twice")
        tasks = _tasks(suite, entry.get("tasks"))
        if entry.get("total_episodes"):  # the data size is held constant across groups
            episodes = max(1, int(budget["total_episodes"]) // len(tasks))
        else:
            episodes = int(entry.get("episodes", budget["episodes"]))
        policy = entry.get("policy", "expert")
        supervision = entry.get("supervision", "rewards")
        jobs, keys = [], []
        expert_key = None
        if policy == "partial":  # a partially trained state-based SAC expert per task, trained first
            expert_key = f"expert partial {suite.name} {','.join(tasks)}"
            jobs.append(Job("expert", expert_key, {"suite": suite.name, "tasks": tasks,
                                                   "steps": int(budget["partial_expert_steps"]), "scale": budget["name"]}))
        for task in tasks:
            sup = supervision.get(task, "rewards") if isinstance(supervision, dict) else supervision
            if sup not in ("rewards", "demonstrations"):
                raise BadInput(f"{where}: supervision must be rewards or demonstrations, got {sup!r}")
            key = f"collect {suite.name} {task} {policy} {episodes} episodes {sup}" + (
                f" {distractors}" if distractors != DEFAULT_DISTRACTORS else "")
            params = {"suite": suite.name, "task": task, "policy": policy, "episodes": episodes,
                      "supervision": sup, "max_steps": budget.get("max_steps"), "scale": budget["name"],
                      "distractors": distractors}
            jobs.append(Job("collect", key, params, needs={"expert": (expert_key,)} if expert_key else {},
                            tags=dict(level_tags)))
            keys.append(key)
        groups[name] = {"label": entry.get("label", name), "tasks": tasks, "jobs": jobs, "keys": keys}
    return groups


def _group(recipe: Recipe, data: Dict, name: str, where: str) -> Dict:
    if name not in data:
        raise BadInput(f"recipe {recipe.name}: {where} uses data group {name!r}; defined: {', '.join(data) or 'none'}")
    return data[name]


def _methods(spec) -> List[str]:
    from tarp_core.objectives import OBJECTIVES, check_method

    if spec == "all":
        return [m for m in OBJECTIVES if m != "policy-bc"]
    for m in spec:
        check_method(m)
    return list(spec)


def _pretrain_jobs(recipe: Recipe, suite, budget: Dict, data: Dict, jobs: List[Job],
                   level_tags: Mapping[str, str]) -> Dict[Tuple[str, str], Job]:
    """(method, data label) -> pretrain job; one per method and data group list."""
    encoders: Dict[Tuple[str, str], Job] = {}
    wants_policy = "policy-transfer" in recipe.raw.get("transfer", {}).get("encoders", [])
    entries = []
    for entry in recipe.raw.get("pretrain", []):
        names = entry.get("data", "expert")
        groups = [_group(recipe, data, n, "[[pretrain]]") for n in ([names] if isinstance(names, str) else names)]
        entries.append((entry, groups, entry.get("label", "+".join(g["label"] for g in groups))))
    compared = len({label for _, _, label in entries}) > 1  # the recipe compares pretraining data
    for entry, groups, label in entries:
        methods = _methods(entry.get("methods", "all"))
        if wants_policy and "policy-bc" not in methods:
            methods.append("policy-bc")  # the policy-transfer baseline's pretrained policy
        collect_keys = tuple(k for g in groups for k in g["keys"])
        tags = {**({"data": label} if compared else {}), **level_tags}
        for method in methods:
            steps = budget["pred_steps"] if method in ("pred-o", "pred-r+o") else budget["pretrain_steps"]
            key = " ".join(w for w in ("pretrain", method, _variant(tags)) if w)
            settings = _settings(recipe, entry, "[[pretrain]]")
            pinned = settings.get(method) if isinstance(settings.get(method), dict) else {}
            shared = {k: v for k, v in settings.items() if not isinstance(v, dict)}
            job = Job("pretrain", key, {"method": method, "suite": suite.name, "steps": int(steps),
                                        "overrides": {**budget.get("pretrain_set", {}), **shared, **pinned}},
                      needs={"files": collect_keys}, tags=tags)
            jobs.append(job)
            encoders[(method, label)] = job
    return encoders


def _transfer_jobs(recipe, suite, budget, data, encoders, jobs, distractors, level_tags) -> None:
    entry = recipe.raw.get("transfer")
    if entry is None:
        return
    tasks = _tasks(suite, entry.get("tasks", "target"))
    if budget["target_tasks"]:
        tasks = tasks[:int(budget["target_tasks"])]
    algo = entry.get("algo", "sac")
    if algo not in ALGOS:
        raise unknown(f"recipe {recipe.name}: algo", algo, ALGOS)
    demos = None
    if algo == "sqil":
        demos = _group(recipe, data, entry.get("demos", "demos"), "[transfer] demos")
    sources = []  # (source label, pretrain job or None), in the order the recipe lists them
    names = entry.get("encoders", ["pretrained"])
    pretrained = [(m, job) for (m, _), job in encoders.items() if m != "policy-bc"]
    named = {name for name in names if name not in BASELINES + ("pretrained",)}
    for name in names:
        if name == "pretrained":  # every pretrained encoder the list does not name on its own
            sources += [(m, job) for m, job in pretrained if m not in named]
        elif name in BASELINES:
            policy = [job for (m, _), job in encoders.items() if m == "policy-bc"]
            sources.append((name, policy[0] if name == "policy-transfer" else None))
        elif any(m == name for m, _ in pretrained):  # one method's encoders, where the list puts them
            sources += [(m, job) for m, job in pretrained if m == name]
        elif name.startswith(EXTERNAL):
            sources.append((name, None))
        else:
            raise unknown(f"recipe {recipe.name}: [transfer] encoder", name,
                          ("pretrained",) + BASELINES + tuple(dict.fromkeys(m for m, _ in pretrained))
                          + ("file:PATH", "plugin:NAME"))
    set_key = "ppo_set" if suite.discrete else "transfer_set"
    overrides = {"steps": int(budget["transfer_steps"]), **budget.get(set_key, {}),
                 **_settings(recipe, entry, "[transfer]")}
    protocols = _feature_protocols(recipe, entry)
    for finetune in entry.get("finetune", [False]):
        for source, pretrain_job in sources:
            if finetune and source in (ORACLE, POLICY_TRANSFER):
                continue  # nothing to finetune / always finetuned
            seeds = budget["trained_encoder_seeds"] if trains_encoder(source, finetune) else budget["seeds"]
            for features in protocols if is_frozen(source, finetune) else [None]:
                for task in tasks:
                    for seed in (int(s) for s in seeds):
                        tags = dict(pretrain_job.tags) if pretrain_job is not None else dict(level_tags)
                        tags.update(finetune="finetuned" if finetunes(source, finetune) else "frozen",
                                    algo=algo)
                        if features is not None:
                            tags["features"] = features
                        key = " ".join(w for w in ("transfer", source, _variant(tags),
                                                   f"({features})" if len(protocols) > 1 and features else "",
                                                   "finetuned" if finetune else "", "sqil" if algo == "sqil" else "",
                                                   task, f"seed {seed}") if w)
                        needs = {"encoder": (pretrain_job.key,)} if pretrain_job is not None else {}
                        if source.startswith(EXTERNAL) and is_frozen(source, finetune) and features != "raw":
                            needs["features_data"] = _features_data(recipe, entry, data)
                        if demos is not None:
                            needs["demos"] = tuple(demos["keys"])
                        jobs.append(Job("transfer", key, {"suite": suite.name, "task": task, "source": source,
                                                          "seed": seed, "finetune": bool(finetune), "algo": algo,
                                                          "size": budget["size"], "overrides": overrides,
                                                          "distractors": distractors, "features": features},
                                        needs=needs, tags=tags))


def _features_data(recipe, entry, data) -> Tuple[str, ...]:
    """The collect jobs whose frames standardise an external encoder's features: [transfer] features_data (a
    data group or a list of them), by default the groups the first [[pretrain]] reads, so that every encoder
    of the recipe is standardised on the same pretraining frames."""
    named = entry.get("features_data")
    if named is None:
        pretrain = recipe.raw.get("pretrain", [])
        if not pretrain:
            raise BadInput(f"recipe {recipe.name}: an encoder file's standardised features need pretraining frames: "
                           f"name a data group with [transfer] features_data, or set features = \"raw\"")
        named = pretrain[0].get("data", "expert")
    names = [named] if isinstance(named, str) else named
    return tuple(k for n in names for k in _group(recipe, data, n, "[transfer] features_data")["keys"])


def _settings(recipe, entry, where: str) -> Dict:
    """An entry's `set`: hyperparameters over the scale's for every run of the entry (a [[pretrain]] entry's may
    also hold one table per method: `set.tarp-cql = {...}`), e.g. the variants an old study ran."""
    settings = entry.get("set", {})
    if not isinstance(settings, dict):
        raise BadInput(f"recipe {recipe.name}: {where} set must be a table of hyperparameters, got {settings!r}")
    return settings


def _feature_protocols(recipe, entry) -> List[str]:
    """The features protocols (tarp_core.runs.transfer.features) a recipe's frozen transfers run under: [transfer]
    features, one name or a list (default the standardised protocol alone)."""
    from tarp_core.runs.transfer.features import DEFAULT, PROTOCOLS

    named = entry.get("features", DEFAULT)
    protocols = [named] if isinstance(named, str) else list(named)
    for protocol in protocols:
        if protocol not in PROTOCOLS:
            raise unknown(f"recipe {recipe.name}: [transfer] features", protocol, PROTOCOLS)
    if not protocols or len(set(protocols)) != len(protocols):
        raise BadInput(f"recipe {recipe.name}: [transfer] features must name each protocol once, got {named!r}")
    return protocols


def _analysis_jobs(recipe, budget, data, encoders, jobs, level_tags) -> None:
    for stage in ("probe", "saliency"):
        entry = recipe.raw.get(stage)
        if entry is None:
            continue
        group = _group(recipe, data, entry.get("data", "probe"), f"[{stage}]")
        names = entry.get("encoders", ["pretrained"])
        for name in names:
            if name not in ("pretrained", SCRATCH) and not name.startswith(EXTERNAL):
                raise unknown(f"recipe {recipe.name}: [{stage}] encoder", name,
                              ("pretrained", SCRATCH, "file:PATH", "plugin:NAME"))
        chosen = [(m, job) for (m, _), job in encoders.items() if m != "policy-bc"] if "pretrained" in names else []
        if SCRATCH in names:
            chosen.append((SCRATCH, None))  # a randomly initialised encoder: what no pretraining keeps
        chosen += [(name, None) for name in names if name.startswith(EXTERNAL)]
        targets = entry.get("targets", ["state", "background"]) if stage == "probe" else ["saliency"]
        for method, pretrain_job in chosen:
            tags = dict(pretrain_job.tags) if pretrain_job is not None else dict(level_tags)
            needs = {"encoder": (pretrain_job.key,)} if pretrain_job is not None else {}
            seeds = budget["probe_seeds"] if stage == "probe" else [0]
            for target in targets:
                for seed in (int(s) for s in seeds):
                    key = " ".join(w for w in (stage, target, method, _variant(tags),
                                               f"seed {seed}" if len(seeds) > 1 else "") if w)
                    params = {"target": target, "steps": int(budget["probe_steps"]), "seed": seed,
                              "frames": int(budget["saliency_frames"]), "encoder": method}
                    jobs.append(Job(stage, key, params, needs={**needs, "files": tuple(group["keys"])}, tags=tags))


def _variant(tags: Mapping[str, str]) -> str:
    """The variant a job belongs to, for its key: its data group and distractor level where the recipe has
    several ("[random]", "[images@hard]", "[random, images@hard]"), else ""."""
    parts = [tags[axis] for axis in ("data", "distractors") if axis in tags]
    return f"[{', '.join(parts)}]" if parts else ""
