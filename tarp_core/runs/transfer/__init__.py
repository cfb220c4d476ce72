"""A transfer run: downstream learning on a target task with a representation, one store run per seed.

    outcomes = run(TransferSpec("dmc", task="run", encoder="3", seeds=(0, 1, 2)), store)

The learner is chosen here and nowhere else (`learner`): PPO on suites with discrete actions, else
SAC, or SQIL (SAC on expert demonstrations) with algo "sqil". The seeds train together as members
of one batched SAC, at most `seed_batch` per process. Checkpoints go to <workspace>/checkpoints/.
With `reuse`, a seed whose completed run (this spec's key at that seed) still has its agent file is
reused, and an unfinished run of it (interrupted, failed, abandoned) continues from its checkpoint in
the same run. A SAC batch shares one clock, so resumed seeds continue in batches of those checkpointed at
the same step, and the fresh seeds then train as one batch of their own; PPO seeds continue one by one.

This module and tarp_core.runs.transfer.learners are the only ones of a transfer that read the env
registry and open store runs: here the spec is checked, its learner and config resolved and its seeds
sorted into reused, resumed and fresh; learners opens the runs and trains them.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Tuple

from tarp_core.encoder_sources import is_policy_transfer, trains_encoder
from tarp_core.errors import BadInput
from tarp_core.progress import ProgressFn, no_progress
from tarp_core.runs.spec import ComputeOptions, Outcome, distinct_ids, finished_run, spec_key
from tarp_core.runs.transfer.learners import resume_runs, run_config, train_ppo, train_seeds

ALGOS = ("sac", "sqil")  # chosen by name; PPO is what discrete suites get


@dataclass(frozen=True)
class TransferSpec(ComputeOptions):
    suite: str
    encoder: str                        # pretrain run id, checkpoint file, scratch, oracle, policy-transfer[:<id>],
                                        # file:PATH (TorchScript), plugin:NAME
    task: Optional[str] = None          # default: the suite's first target task
    seeds: Tuple[int, ...] = (0,)
    algo: Optional[str] = None          # sac | sqil; None: sac, or PPO on discrete suites
    size: str = "small"
    finetune: bool = False
    distractors: str = "images"
    overrides: Dict = field(default_factory=dict)
    demos: Tuple[str, ...] = ()         # SQIL's demonstration files (default: the store's newest expert dataset)
    seed_batch: Optional[int] = None    # at most this many seeds per process (None: all)
    features: Optional[str] = None      # a frozen encoder's protocol: standardised (None: the default) | raw
    features_data: Tuple[str, ...] = ()  # a standardised encoder's frames (default: its pretraining datasets)
    threads: Optional[int] = field(default=None, kw_only=True)  # torch threads (None: the process's setting)

    kind = "transfer"
    TUPLE_FIELDS = ("seeds", "demos", "features_data")


def learner(spec: TransferSpec) -> str:
    """ppo | sac | sqil: the one place the learner is chosen."""
    from tarp_core.envs import get_suite

    if spec.algo not in (None, *ALGOS):
        raise BadInput(f"unknown --algo {spec.algo!r}; accepted: {', '.join(ALGOS)}")
    discrete = get_suite(spec.suite).discrete
    if spec.algo is not None and discrete:
        raise BadInput(f"--algo {spec.algo} needs continuous actions; suite {spec.suite} has discrete actions "
                       "(PPO, no --algo)")
    return "ppo" if discrete else spec.algo or "sac"


def target_task(spec: TransferSpec) -> str:
    from tarp_core.envs import get_suite

    suite = get_suite(spec.suite)
    return suite.check_task(spec.task or suite.target_tasks[0])


def learner_config(spec: TransferSpec) -> Dict:
    """The learner's hyperparameters: its preset at `size` with the overrides; `env.*` overrides (the
    env's image size, frame stack, action repeat: tarp_core.envs.ENV_OPTIONS) are kept beside them,
    and a frozen encoder's features protocol (tarp_core.runs.transfer.features), so that the run's key and a
    resumed run see them."""
    from tarp_core.config import ppo_config, sac_config, sqil_config
    from tarp_core.envs import env_options
    from tarp_core.external_encoders import identity
    from tarp_core.encoder_sources import is_frozen
    from tarp_core.runs.transfer.features import features_config

    make = {"ppo": ppo_config, "sac": sac_config, "sqil": sqil_config}[learner(spec)]
    _, hyperparameters = env_options(spec.overrides)  # refuses an unknown env.* key or a bad value
    env = {k: v for k, v in spec.overrides.items() if k not in hyperparameters}
    features = features_config(spec.features, [str(spec.path(d)) for d in spec.features_data],
                               is_frozen(spec.encoder, spec.finetune))
    config = make(spec.suite, spec.size, hyperparameters)
    config.update(oracle_state_config(spec))
    config.update(identity(spec.encoder))  # an external encoder's checksum (a plug-in's version): in the key
    for augment in ("sac.augment", "ppo.augment"):
        if augment in config and not trains_encoder(spec.encoder, spec.finetune):  # frozen features, the
            # oracle's state: no frames
            if hyperparameters.get(augment, "none") != "none":
                raise BadInput(f"{augment}={hyperparameters[augment]} shifts the frames of an encoder trained "
                               f"by RL (scratch, --finetune, policy-transfer); {spec.encoder} trains none")
            config[augment] = "none"
    return {**config, **env, **features}


def oracle_state_config(spec: TransferSpec) -> Dict:
    """{"state": "scaled"} for an oracle transfer on a suite whose state has a scale (Suite.state_scale: the
    oracle reads each field over its typical magnitude), else nothing. Recorded, so that the key tells it from
    the runs made before it (tarp_core.store.keys.LEGACY_VALUES: "raw")."""
    from tarp_core.envs import get_suite

    if spec.encoder != "oracle" or get_suite(spec.suite).state_scale is None:
        return {}
    return {"state": "scaled"}


def recorded_config(spec: TransferSpec, config: Dict, rep=None) -> Dict:
    """What the spec's runs record of `config` (learners.run_config; without `rep`, the entries the
    key is computed from)."""
    return run_config(config, spec.encoder, spec.finetune, spec.distractors, learner(spec), rep)


def demo_files(spec: TransferSpec, store, task: str) -> List[str]:
    """SQIL's demonstration files: the spec's (under the workspace), else the store's newest expert
    dataset of the task; none for the other learners."""
    if learner(spec) != "sqil":
        return []
    if spec.demos:
        return [str(spec.path(d)) for d in spec.demos]
    return [newest_demos(store, spec.suite, task)]


def newest_demos(store, suite: str, task: str) -> str:
    """The newest expert dataset of (suite, task) the store knows whose file still exists."""
    from tarp_core.rl.sqil import collect_hint

    records = [r for r in store.list_datasets(suite=suite, task=task)
               if r.policy == "expert" and os.path.exists(r.path)]
    if not records:
        raise BadInput(f"no expert demonstrations of {suite} task {task} in the store; collect them with "
                       f"`{collect_hint(suite, task)}` or name a dataset file with --demos")
    return max(records, key=lambda r: (r.updated_at or r.created_at, r.id)).path


def keys(spec: TransferSpec, store=None, register: bool = True) -> Dict[int, str]:
    """{seed: key}: the key of each seed's run (SQIL's default demonstrations need the store); with
    `register` False, files the store does not know are keyed by their bytes and not registered."""
    config = recorded_config(spec, learner_config(spec))
    task = target_task(spec)
    files = demo_files(spec, store, task) + list(config.get("features.data", []))
    return {seed: spec_key("transfer", None, spec.suite, task, seed, config, files, store, register)
            for seed in spec.seeds}


def dry_run(spec: TransferSpec, store) -> List[Dict]:
    """What `run(spec)` would do, checked as `run` checks it, recording nothing: for each seed its key, the
    config the key is computed from, with the representation's kind, its action repeat and the device, as
    the run records them (beside them it records its torch threads and seed batch), and what the store holds
    of the key (`stored_state`: with reuse, a done run is reused and an unfinished one continued)."""
    from tarp_core.devices import describe_device, resolve_device
    from tarp_core.runs.spec import stored_state

    checked = check(spec, store)
    config = recorded_config(spec, checked.config, checked.representation)
    config.update(describe_device(resolve_device(spec.device)))
    return [{"kind": "transfer", "suite": spec.suite, "task": checked.task, "seed": seed, "key": key,
             "config": config, **stored_state(store, key)}
            for seed, key in keys(spec, store, register=False).items()]


@dataclass(frozen=True)
class Checked:
    """What `check` resolved for a transfer spec."""

    task: str
    config: Dict                       # the learner's (learner_config)
    demos: List[str]                   # SQIL's demonstration files
    representation: Any                # tarp_core.rl.representation.Representation of spec.encoder


def check(spec: TransferSpec, store) -> Checked:
    """What the runs need, after refusing, before any run starts, what cannot run: a bad algo, a
    baseline the learner cannot use, a missing encoder or demonstrations. Hand it to `run` to have it
    used rather than resolved again."""
    from tarp_core.envs import get_suite
    from tarp_core.envs.distractors import DistractorSpec
    from tarp_core.runs.transfer.features import statistics_files
    from tarp_core.runs.transfer.representation import resolve_representation

    task = target_task(spec)
    distinct_ids(spec.seeds)
    DistractorSpec.parse(spec.distractors)
    algo = learner(spec)
    if algo == "sqil" and is_policy_transfer(spec.encoder):
        raise BadInput("--algo sqil learns its own policy; policy-transfer (a pretrained SAC actor) is for --algo sac")
    if spec.demos and algo != "sqil":
        raise BadInput("--demos is for --algo sqil")
    config = learner_config(spec)
    # A bad encoder is refused here (policy-transfer: its policy is pretrained later if the store has none).
    rep = resolve_representation(spec.encoder, spec.suite, spec.finetune, store, config=config)
    if config.get("features") == "standardised":  # the frames its statistics need are there and fit
        statistics_files(config, rep, store, get_suite(spec.suite))
    return Checked(task, config, demo_files(spec, store, task), rep)


def run(spec: TransferSpec, store, progress: ProgressFn = no_progress,
        checked: Optional[Checked] = None) -> List[Outcome]:
    """Train (or, with `reuse`, find or continue) each seed's run; one Outcome per seed, in seed order.
    `checked` is check(spec, store) when the caller has already checked the spec."""
    import torch

    previous = torch.get_num_threads()
    if spec.threads is not None:
        torch.set_num_threads(int(spec.threads))
    try:
        return _run(spec, store, progress, checked or check(spec, store))
    finally:
        torch.set_num_threads(previous)


def _run(spec, store, progress, checked: Checked) -> List[Outcome]:
    from tarp_core.store import RESUMABLE_STATUSES

    task, config, demos, rep = checked.task, checked.config, checked.demos, checked.representation
    algo = learner(spec)
    outcomes: Dict[int, Outcome] = {}
    resume: Dict[int, int] = {}
    if spec.reuse:
        for seed, this in keys(spec, store).items():
            # Its evaluation curve, in the store, is what a transfer gives: nothing reads a finished run's
            # agent file, so a completed run whose file is gone (another machine) is still done.
            found = finished_run(store, this)
            if found is not None:
                outcomes[seed] = Outcome(found, "reused")
            elif (unfinished := store.find_by_key(this, RESUMABLE_STATUSES)) is not None:
                resume[seed] = unfinished.id
    fresh = [seed for seed in spec.seeds if seed not in outcomes and seed not in resume]
    checkpoints = spec.path("checkpoints")
    if resume:
        for run_id in resume_runs(list(resume.values()), store, progress=progress, checkpoint_root=checkpoints,
                                  device=spec.device):
            outcomes[store.get_run(run_id).seed] = Outcome(run_id)
    if fresh and is_policy_transfer(spec.encoder) and rep.encoder is None:  # pretrain the policy once, first
        ensure_policy(spec, config, store, progress)
        rep = None  # resolved again by the learner, with the policy now in the store
    if fresh and rep is not None and algo != "ppo":  # a frozen encoder's statistics once, for every batch
        # of its seeds (PPO resolves its representation per seed, in train_ppo)
        from tarp_core.envs import get_suite
        from tarp_core.runs.transfer.features import standardise

        rep = standardise(rep, config, store, get_suite(spec.suite), progress)
    batch = len(fresh) if spec.seed_batch is None else int(spec.seed_batch)
    for first in range(0, len(fresh), max(batch, 1)):
        seeds = fresh[first:first + batch]
        for seed, run_id in zip(seeds, _train(spec, task, algo, config, demos, seeds, store, progress, checkpoints,
                                              rep)):
            outcomes[seed] = Outcome(run_id)
    return [outcomes[seed] for seed in spec.seeds]


def ensure_policy(spec: TransferSpec, config: Dict, store, progress: ProgressFn = no_progress) -> int:
    """The policy-bc run a policy-transfer starts from: the one it names, or the store's newest that fits
    the learner's actor, or one pretrained now (the suite's default datasets under the workspace)."""
    import torch

    from tarp_core.runs.transfer.policy_source import POLICY_METHOD, policy_overrides, policy_run
    from tarp_core.runs import pretrain

    found = policy_run(spec.encoder, spec.suite, config, store)
    if found is not None:
        return found
    overrides = {**policy_overrides(config), "threads": torch.get_num_threads()}
    policy = pretrain.PretrainSpec(POLICY_METHOD, suite=spec.suite, overrides=overrides, workspace=spec.workspace)
    return pretrain.run(policy, store, progress).run_id


def _train(spec, task, algo, config, demos, seeds, store, progress, checkpoints, rep) -> List[int]:
    if algo == "ppo":  # one seed at a time; each resolves its own representation: a scratch
        # encoder is drawn after its seed is set, and a finetuned one is trained in place
        return [train_ppo(spec.suite, task, spec.encoder, config, seed=seed, finetune=spec.finetune,
                          distractors=spec.distractors, store=store, progress=progress,
                          checkpoint_root=checkpoints, device=spec.device) for seed in seeds]
    imitation = None
    if algo == "sqil":
        from tarp_core.rl.sqil import SQILDemos

        imitation = SQILDemos(demos, config)
    return train_seeds(spec.suite, task, spec.encoder, config, seeds, finetune=spec.finetune,
                       distractors=spec.distractors, store=store, progress=progress, checkpoint_root=checkpoints,
                       imitation=imitation, device=spec.device, representation=rep)


def resume(run_ids: List[int], store, workspace: str, progress: ProgressFn = no_progress,
           device: str = "cpu") -> List[int]:
    """Continue killed or interrupted transfer runs (SAC, SQIL, PPO) from their checkpoints under
    <workspace>/checkpoints/, in the same runs."""
    from tarp_core.runs.spec import workspace_path

    return resume_runs(run_ids, store, progress=progress, checkpoint_root=workspace_path(workspace, "checkpoints"),
                       device=device)
