"""A recipe job as its run layer spec (tarp_core.runs): one builder per stage, (job, inputs, context) -> spec,
with reuse on (a completed run of the spec's key whose files are still here is reused, an unfinished one
continues from its checkpoint where its kind keeps one), and each stage behind one protocol, `STAGES[stage]`
(a Stage: its spec, each job's key, its run, and what a completed run gives the jobs after it). The
executors' job body (tarp_core.executors.jobs) runs stages; `tarp experiment show`
(tarp_core.recipes.status) keys them; neither knows a stage by name.

`context` is the runner's: store_url, root (every file lands under it), workers, threads, device.
Datasets land under datasets/recipes/<scale>-<episodes>ep[-<max>steps][-demos][-<distractors>]/ (the
same collection settings give the same folder, so recipes share data), partially trained experts under
checkpoints/recipes/partial-experts-<scale>/.
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Dict, List

from tarp_core.encoder_sources import POLICY_TRANSFER, policy_transfer_of
from tarp_core.paths import recipe_datasets
from tarp_core.recipes.recipe import DEFAULT_DISTRACTORS


def expert_spec(job, inputs, context):
    from tarp_core.runs import expert

    p = job.params
    out = Path(context["root"]) / "checkpoints" / "recipes" / f"partial-experts-{p['scale']}"
    return expert.ExpertSpec(p["suite"], tuple(p["tasks"]), seed=0, overrides={"steps": p["steps"]}, out=str(out),
                             method="partial", threads=context["threads"], device=context["device"], reuse=True,
                             workspace=context["root"])


def collect_spec(job, inputs, context):
    from tarp_core.runs import collect

    p = job.params
    policy = p["policy"]
    if policy == "partial":
        policy = "checkpoint:" + inputs["expert"][0][p["task"]]
    distractors = p.get("distractors", DEFAULT_DISTRACTORS)
    folder = (f"{p['scale']}-{p['episodes']}ep" + (f"-{p['max_steps']}steps" if p["max_steps"] else "")
              + ("-demos" if p["supervision"] == "demonstrations" else "")
              + (f"-{path_safe(distractors)}" if distractors != DEFAULT_DISTRACTORS else ""))  # one per setting
    return collect.CollectSpec(p["suite"], (p["task"],), policy=policy, episodes=p["episodes"], seed=0,
                               workers=context["workers"], supervision=p["supervision"], max_steps=p["max_steps"],
                               distractors=distractors,
                               out=str(recipe_datasets(folder)), reuse=True,
                               workspace=context["root"])


def pretrain_spec(job, inputs, context):
    from tarp_core.runs import pretrain

    p = job.params
    return pretrain.PretrainSpec(p["method"], suite=p["suite"], data=tuple(str(f) for f in inputs["files"]),
                                 overrides={**p["overrides"], "steps": p["steps"], "threads": context["threads"],
                                            "device": context["device"]},
                                 reuse=True, workspace=context["root"])


def path_safe(text: str) -> str:
    """A distractor spec as a folder-name part (a davis:<path> spec holds slashes)."""
    return re.sub(r"[^A-Za-z0-9@.]+", "-", text).strip("-")


def transfer_spec(jobs, inputs, context):
    """One spec of all the seeds of transfer jobs that differ only in the seed."""
    from tarp_core.runs import transfer

    p = jobs[0].params
    source = external_under_root(p["source"], context)
    if "encoder" in jobs[0].needs:
        run_id = inputs["encoder"][0]
        source = policy_transfer_of(run_id) if source == POLICY_TRANSFER else str(run_id)
    return transfer.TransferSpec(p["suite"], source, task=p["task"], seeds=tuple(j.params["seed"] for j in jobs),
                                 algo=None if p["algo"] == "sac" else p["algo"], size=p["size"],
                                 finetune=p["finetune"], distractors=p.get("distractors", DEFAULT_DISTRACTORS),
                                 overrides=p["overrides"],
                                 demos=tuple(str(f) for f in inputs.get("demos", ())), device=context["device"],
                                 features=p.get("features"), features_data=tuple(inputs.get("features_data", ())),
                                 reuse=True, workspace=context["root"])


def analysed_encoder(job, inputs, context) -> str:
    """The encoder a probe or saliency job analyses: its pretrain job's run, a baseline (scratch) or an
    external encoder."""
    return str(inputs["encoder"][0]) if "encoder" in job.needs else external_under_root(job.params["encoder"], context)


def external_under_root(source: str, context) -> str:
    """A recipe's `file:PATH` with a relative PATH names a file under the recipe's root (--root)."""
    from pathlib import Path

    from tarp_core.external_encoders import FILE_PREFIX

    path = source[len(FILE_PREFIX):]
    if not source.startswith(FILE_PREFIX) or Path(path).is_absolute():
        return source
    return FILE_PREFIX + str(Path(context["root"]) / path)


def probe_spec(job, inputs, context):
    from tarp_core.runs import probe

    p = job.params
    overrides = {k: p[k] for k in ("steps", "seed") if p.get(k) is not None}
    return probe.ProbeSpec(analysed_encoder(job, inputs, context), p["target"], data=tuple(str(f) for f in inputs["files"]),
                           overrides=overrides, threads=context["threads"], device=context["device"], reuse=True,
                           workspace=context["root"])


def saliency_spec(job, inputs, context):
    from tarp_core.runs import saliency

    return saliency.SaliencySpec(analysed_encoder(job, inputs, context), data=tuple(str(f) for f in inputs["files"]),
                                 frames=job.params["frames"], out="saliency", threads=context["threads"],
                                 device=context["device"], reuse=True, workspace=context["root"])


# ---- the stages behind one protocol ---------------------------------------------------------------------

@dataclass(frozen=True)
class Stage:
    """What the runner and `experiment show` need of one stage. `jobs` is one job, or (transfers) a batch
    of jobs that differ only in their seed; `inputs` what the jobs before them gave (a collection's file,
    a pretraining's run id)."""
    spec: Callable      # (jobs, inputs, context) -> the run layer spec of the jobs
    key: Callable       # (spec, job, store) -> the key of the job's run (files the store lacks keyed by bytes)
    run: Callable       # (spec, store, progress) -> [Outcome], one per job, in the jobs' order
    output: Callable = lambda spec, job, run_id, store: run_id  # what the job's completed run gives later jobs


def _files(spec) -> List[str]:
    return [str(f) for f in getattr(spec, "data", ())]


def _collected(spec, job, run_id, store) -> str:
    """A collection's file: the path its run recorded (on a copy of a study's store, the study's own: the
    store knows that file's checksum), or where the spec puts it (a complete file found without a run)."""
    from tarp_core.runs import collect

    recorded = store.get_run(run_id).config.get("path") if run_id is not None else None
    return recorded or str(collect.output_path(spec, job.params["task"]))


def _one(run):
    return lambda spec, store, progress: [run(spec, store, progress)]


@functools.lru_cache(maxsize=None)  # built once, on first use (the run modules are imported lazily)
def _stages() -> Dict[str, Stage]:
    from tarp_core.runs import collect, expert, pretrain, probe, saliency, transfer

    single = lambda build: lambda jobs, inputs, context: build(jobs[0], inputs, context)  # noqa: E731
    return {
        "expert": Stage(single(expert_spec), lambda spec, job, store: expert.key(spec), _one(expert.run),
                        lambda spec, job, run_id, store: {t: str(p) for t, p in expert.weight_paths(spec).items()}),
        "collect": Stage(single(collect_spec), lambda spec, job, store: collect.key(spec, job.params["task"]),
                         collect.run, _collected),
        "pretrain": Stage(single(pretrain_spec),
                          lambda spec, job, store: pretrain.key(spec, store, _files(spec), register=False),
                          _one(pretrain.run)),
        "transfer": Stage(transfer_spec,
                          lambda spec, job, store: transfer.keys(spec, store, register=False)[int(job.params["seed"])],
                          transfer.run),
        "probe": Stage(single(probe_spec), lambda spec, job, store: probe.key(spec, store, _files(spec),
                                                                               register=False), _one(probe.run)),
        "saliency": Stage(single(saliency_spec), lambda spec, job, store: saliency.key(spec, store, _files(spec),
                                                                                        register=False),
                          _one(saliency.run)),
    }


def stage(name: str) -> Stage:
    """The Stage of a recipe stage name (one of tarp_core.recipes.recipe.STAGES)."""
    return _stages()[name]
