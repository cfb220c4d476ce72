"""A recipe job as its run layer spec (tarp_core.runs): one builder per stage, (job, inputs, context) -> spec,
with reuse on (a completed run of the spec's key whose files are still here is reused, an unfinished one
continues from its checkpoint where its kind keeps one). The executors' job bodies
(tarp_core.executors.jobs) run these specs; `tarp experiment show` (tarp_core.recipes.status) keys them.

`context` is the runner's: store_url, root (every file lands under it), workers, threads, device.
Datasets land under datasets/recipes/<scale>-<episodes>ep[-<max>steps][-demos][-<distractors>]/ (the
same collection settings give the same folder, so recipes share data), partially trained experts under
checkpoints/recipes/partial-experts-<scale>/.
"""

from __future__ import annotations

import re
from pathlib import Path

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
