"""A transfer run: downstream learning on a target task with a representation, one store run per seed.

    outcomes = run(TransferSpec("dmc", task="run", encoder="3", seeds=(0, 1, 2)), store)

The learner is chosen here and nowhere else (`learner`): PPO on suites with discrete actions, else
SAC, or SQIL (SAC on expert demonstrations) with algo "sqil". The seeds train together as members
of one batched SAC, at most `seed_batch` per process. Checkpoints go to <workspace>/checkpoints/.
With `reuse`, a seed whose completed run (this spec's key at that seed) still has its agent file is
reused, and an unfinished SAC/SQIL run of it (interrupted, failed, abandoned) continues from its
checkpoint in the same run. A batch shares one clock, so resumed seeds continue in batches of those
checkpointed at the same step, and the fresh seeds then train as one batch of their own.

This module is the only one of a transfer that reads the env registry and opens store runs: it
resolves the representation and its env options (tarp_core.runs.representation), builds the envs
(tarp_core.envs.members), opens or reopens each seed's run, hands the opened runs and the built envs
to the learner (tarp_core.rl.transfer.SACTransfer, tarp_core.rl.ppo_transfer.PPOTransfer) and
records each run's end and agent file. `train_seeds` and `train_ppo` do this for a resolved learner
config (the spec's run(), `resume_runs` and benchmarks call them).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

from tarp_core.errors import BadInput
from tarp_core.progress import ProgressFn, no_progress
from tarp_core.runs.spec import ComputeOptions, Outcome, checkpoint_present, finished_run, spec_key

ALGOS = ("sac", "sqil")  # chosen by name; PPO is what discrete suites get


@dataclass(frozen=True)
class TransferSpec(ComputeOptions):
    suite: str
    encoder: str                        # pretrain run id, checkpoint file, scratch, oracle, policy-transfer[:<id>]
    task: Optional[str] = None          # default: the suite's first target task
    seeds: Tuple[int, ...] = (0,)
    algo: Optional[str] = None          # sac | sqil; None: sac, or PPO on discrete suites
    size: str = "small"
    finetune: bool = False
    distractors: str = "images"
    overrides: Dict = field(default_factory=dict)
    demos: Tuple[str, ...] = ()         # SQIL's demonstration files (default: the store's newest expert dataset)
    seed_batch: Optional[int] = None    # at most this many seeds per process (None: all)
    threads: Optional[int] = field(default=None, kw_only=True)  # torch threads (None: the process's setting)

    kind = "transfer"
    TUPLE_FIELDS = ("seeds", "demos")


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
    so that the run's key and a resumed run see them."""
    from tarp_core.config import ppo_config, sac_config, sqil_config
    from tarp_core.envs import env_options

    make = {"ppo": ppo_config, "sac": sac_config, "sqil": sqil_config}[learner(spec)]
    _, hyperparameters = env_options(spec.overrides)  # refuses an unknown env.* key or a bad value
    env = {k: v for k, v in spec.overrides.items() if k not in hyperparameters}
    return {**make(spec.suite, spec.size, hyperparameters), **env}


def recorded_config(spec: TransferSpec, config: Dict) -> Dict:
    """`config` plus what the learner records beside it (the keys tarp_core.store.keys does not derive)."""
    from tarp_core.rl.policy_transfer import is_policy_transfer

    algo = learner(spec)
    finetune = bool(spec.finetune) or (algo != "ppo" and is_policy_transfer(spec.encoder))
    return dict(config, encoder=str(spec.encoder), finetune=finetune, distractors=spec.distractors, algo=algo)


def demo_files(spec: TransferSpec, store, task: str) -> List[str]:
    """SQIL's demonstration files: the spec's (under the workspace), else the store's newest expert
    dataset of the task; none for the other learners."""
    if learner(spec) != "sqil":
        return []
    if spec.demos:
        return [str(spec.path(d)) for d in spec.demos]
    from tarp_core.rl.sqil import default_demos

    return [default_demos(store, spec.suite, task)]


def keys(spec: TransferSpec, store=None) -> Dict[int, str]:
    """{seed: key}: the key of each seed's run (SQIL's default demonstrations need the store)."""
    config = recorded_config(spec, learner_config(spec))
    task = target_task(spec)
    files = demo_files(spec, store, task)
    return {seed: spec_key("transfer", None, spec.suite, task, seed, config, files, store) for seed in spec.seeds}


def check(spec: TransferSpec, store) -> Tuple[str, Dict, List[str]]:
    """(task, learner config, demonstration files) after refusing, before any run starts, what cannot
    run: a bad algo, a baseline the learner cannot use, a missing encoder or demonstrations."""
    from tarp_core.envs.distractors import DistractorSpec
    from tarp_core.rl.policy_transfer import is_policy_transfer
    from tarp_core.runs.representation import resolve_representation

    task = target_task(spec)
    if len(set(spec.seeds)) != len(spec.seeds) or not spec.seeds:
        raise BadInput(f"seeds must be given and differ, got {list(spec.seeds)}")
    DistractorSpec.parse(spec.distractors)
    algo = learner(spec)
    if algo == "sqil" and is_policy_transfer(spec.encoder):
        raise BadInput("--algo sqil learns its own policy; policy-transfer (a pretrained SAC actor) is for --algo sac")
    if spec.demos and algo != "sqil":
        raise BadInput("--demos is for --algo sqil")
    config = learner_config(spec)
    if algo == "ppo" and is_policy_transfer(spec.encoder):
        raise BadInput(f"policy-transfer finetunes a SAC policy; suite {spec.suite} has discrete actions (PPO)")
    # A bad encoder is refused here (policy-transfer: its policy is pretrained later if the store has none).
    resolve_representation(spec.encoder, spec.suite, spec.finetune, store, config=config)
    return task, config, demo_files(spec, store, task)


def run(spec: TransferSpec, store, progress: ProgressFn = no_progress) -> List[Outcome]:
    """Train (or, with `reuse`, find or continue) each seed's run; one Outcome per seed, in seed order."""
    import torch

    previous = torch.get_num_threads()
    if spec.threads is not None:
        torch.set_num_threads(int(spec.threads))
    try:
        return _run(spec, store, progress)
    finally:
        torch.set_num_threads(previous)


def _run(spec, store, progress) -> List[Outcome]:
    from tarp_core.rl.policy_transfer import is_policy_transfer
    from tarp_core.store import RESUMABLE_STATUSES

    task, config, demos = check(spec, store)
    algo = learner(spec)
    outcomes: Dict[int, Outcome] = {}
    resume: Dict[int, int] = {}
    if spec.reuse:
        for seed, this in keys(spec, store).items():
            found = finished_run(store, this, checkpoint_present)
            if found is not None:
                outcomes[seed] = Outcome(found, "reused")
            elif algo != "ppo" and (unfinished := store.find_by_key(this, RESUMABLE_STATUSES)) is not None:
                resume[seed] = unfinished.id
    fresh = [seed for seed in spec.seeds if seed not in outcomes and seed not in resume]
    checkpoints = spec.path("checkpoints")
    if resume:
        for run_id in resume_runs(list(resume.values()), store, progress=progress, checkpoint_root=checkpoints,
                                  device=spec.device):
            outcomes[store.get_run(run_id).seed] = Outcome(run_id)
    if fresh and is_policy_transfer(spec.encoder):  # pretrain the policy once, before the first seed
        ensure_policy(spec, config, store, progress)
    batch = len(fresh) if spec.seed_batch is None else int(spec.seed_batch)
    for first in range(0, len(fresh), max(batch, 1)):
        seeds = fresh[first:first + batch]
        for seed, run_id in zip(seeds, _train(spec, task, algo, config, demos, seeds, store, progress, checkpoints)):
            outcomes[seed] = Outcome(run_id)
    return [outcomes[seed] for seed in spec.seeds]


def ensure_policy(spec: TransferSpec, config: Dict, store, progress: ProgressFn = no_progress) -> int:
    """The policy-bc run a policy-transfer starts from: the one it names, or the store's newest that fits
    this SAC actor, or one pretrained now (the suite's default datasets under the workspace)."""
    import torch

    from tarp_core.rl.policy_transfer import POLICY_METHOD, policy_overrides, policy_run
    from tarp_core.runs import pretrain

    found = policy_run(spec.encoder, spec.suite, config, store)
    if found is not None:
        return found
    overrides = {**policy_overrides(config), "threads": torch.get_num_threads()}
    policy = pretrain.PretrainSpec(POLICY_METHOD, suite=spec.suite, overrides=overrides, workspace=spec.workspace)
    return pretrain.run(policy, store, progress).run_id


def _train(spec, task, algo, config, demos, seeds, store, progress, checkpoints) -> List[int]:
    if algo == "ppo":  # one seed at a time, no resumption
        return [train_ppo(spec.suite, task, spec.encoder, config, seed=seed, finetune=spec.finetune,
                          distractors=spec.distractors, store=store, progress=progress,
                          checkpoint_root=checkpoints, device=spec.device) for seed in seeds]
    imitation = None
    if algo == "sqil":
        from tarp_core.rl.sqil import sqil_demos

        imitation = sqil_demos(demos, config)
    return train_seeds(spec.suite, task, spec.encoder, config, seeds, finetune=spec.finetune,
                       distractors=spec.distractors, store=store, progress=progress, checkpoint_root=checkpoints,
                       imitation=imitation, device=spec.device)


def resume(run_ids: List[int], store, workspace: str, progress: ProgressFn = no_progress,
           device: str = "cpu") -> List[int]:
    """Continue killed or interrupted SAC/SQIL transfer runs from their checkpoints under
    <workspace>/checkpoints/, in the same runs."""
    from tarp_core.runs.spec import workspace_path

    return resume_runs(run_ids, store, progress=progress, checkpoint_root=workspace_path(workspace, "checkpoints"),
                       device=device)


def checkpoint_folder(root: Path, store, run_id: int) -> Path:
    """`transfer-<run id>-<store uid prefix>`: run ids restart in every store, folders must not."""
    from tarp_core.checkpoint_identity import store_uid

    uid = store_uid(store)
    return Path(root) / (f"transfer-{run_id}-{uid[:8]}" if uid else f"transfer-{run_id}")


def train_seeds(suite: str, task: str, source: str, config: Dict, seeds: Sequence[int], finetune: bool = False,
                distractors: str = "images", store=None, progress: ProgressFn = no_progress, *,
                checkpoint_root: Path, imitation=None, device: str = "cpu",
                env_workers: Optional[bool] = None, resume: Optional[Dict[int, int]] = None) -> List[int]:
    """Train SAC on `task` with the representation named by `source`, one batch member per seed; returns
    the run ids in the order of `seeds`.

    `config` is the learner's (tarp_core.config.sac_config or sqil_config, with `env.*` keys); the
    learning curves go to the store as metric "eval/return" at step = env steps. `imitation`
    (tarp_core.rl.sqil.SQILDemos) turns SAC into SQIL. `env_workers` puts each seed's envs in a worker
    process (default: when there are several seeds). `resume` maps seeds to the runs they continue
    (see `resume_runs`).
    """
    import torch

    from tarp_core.devices import describe_device, resolve_device
    from tarp_core.envs import get_suite
    from tarp_core.envs.members import EnvSpec, MemberEnvs
    from tarp_core.rl.transfer import SACTransfer
    from tarp_core.runs.representation import resolve_representation

    if store is None:  # the run layer passes its store; no default store in the working directory
        raise TypeError("a transfer needs the experiment store")
    seeds = [int(s) for s in seeds]
    if len(set(seeds)) != len(seeds):
        raise BadInput(f"seeds must differ, got {seeds}")
    resume = dict(resume or {})
    s = get_suite(suite)
    s.check_task(task)
    torch_device = resolve_device(device)
    rep = resolve_representation(source, suite, finetune, store, config=config)
    if rep.kind == "trained" and rep.encoder is None:  # policy-transfer before its policy was pretrained
        raise BadInput(f"no completed policy-bc run in the store fits this SAC actor; pretrain one with `tarp pretrain "
                       f"--method policy-bc --env {suite} --set policy.hidden={config['sac.hidden']} --set "
                       f"policy.layers={config['sac.layers']}`")
    if imitation is not None:
        if rep.actor is not None:
            raise BadInput("SQIL learns its own policy; policy-transfer (a pretrained SAC actor) is for --algo sac")
        # read, check, register them before any run starts
        imitation.prepare(store, suite, task, rep.env_options, channels=s.channels)
    observation = "state" if rep.kind == "oracle" else "pixels"
    episode_steps = config.get("episode_steps")
    repeat = rep.env_options["action_repeat"]
    config = dict(config, encoder=str(source), finetune=bool(finetune) or rep.actor is not None,
                  distractors=distractors, representation=rep.kind, action_repeat=repeat, algo="sac")
    config.update(imitation.config if imitation is not None else {})  # algo "sqil", its demos
    config.update(describe_device(torch_device), threads=torch.get_num_threads(), seed_batch=len(seeds))

    specs = [EnvSpec(suite, task, seed, distractors, observation, episode_steps, rep.env_options) for seed in seeds]
    eval_steps = config.get("eval_episode_steps") or episode_steps
    eval_specs = [EnvSpec(suite, task, seed + 10_000, distractors, observation, eval_steps, rep.env_options)
                  for seed in seeds]
    gpu = torch_device.index or 0 if torch_device.type == "cuda" else None
    with MemberEnvs(specs, eval_specs, workers=len(seeds) > 1 if env_workers is None else env_workers,
                    gpu=gpu) as envs:
        batch = SACTransfer(rep, envs, config, seeds, torch_device, imitation)  # refuses before any run opens
        dataset_ids = imitation.dataset_ids if imitation is not None else ()
        runs = _open_runs(store, rep, config, seeds, resume, dataset_ids, suite, task)
        try:
            folders = [checkpoint_folder(checkpoint_root, store, run.id) for run in runs]
            agents = batch.train(runs, folders, [seed in resume for seed in seeds], task=task, progress=progress)
            for run, folder, agent in zip(runs, folders, agents):
                _finish(run, folder, agent)
        except BaseException as exc:
            for run in runs:
                if run.status == "running":
                    run.__exit__(type(exc), exc, exc.__traceback__)
            raise
    return [run.id for run in runs]


def _open_runs(store, rep, config, seeds, resume, dataset_ids, suite, task) -> List:
    """Each seed's run: new, or the run it resumes (its runtime keys updated), in the order of `seeds`."""
    from tarp_core.devices import RUNTIME_KEYS

    runs = []
    try:
        for seed in seeds:
            if seed in resume:
                run = store.resume_run(resume[seed], config={k: config[k] for k in RUNTIME_KEYS if k in config})
            else:
                run = store.start_run(kind="transfer", method=rep.label, suite=suite, task=task, seed=seed,
                                      config=config, parent_id=rep.parent_run)
                for dataset_id in dataset_ids:
                    run.use_dataset(dataset_id)
            runs.append(run)
    except BaseException as exc:
        for run in runs:
            run.__exit__(type(exc), exc, exc.__traceback__)
        raise
    return runs


def _finish(run, folder: Path, agent: Path) -> None:
    """The trained agent file as the run's checkpoint; the resume state goes; the run is completed."""
    from tarp_core.rl.transfer import RESUME_FILE

    run.set_checkpoint(str(agent))
    run.add_artifact("checkpoint", str(agent))
    (Path(folder) / RESUME_FILE).unlink(missing_ok=True)
    run.finish("completed")


def train_ppo(suite: str, task: str, source, config: Dict, seed: int = 0, finetune: bool = False,
              distractors: str = "none", store=None, progress: ProgressFn = no_progress, *,
              checkpoint_root: Path, device: str = "cpu") -> int:
    """Train PPO on `task` with the representation named by `source` (or already resolved, a
    tarp_core.rl.transfer.Representation); returns the run id.

    `config` is tarp_core.config.ppo_config(...). The learning curve goes to the store as
    metric "eval/return" at step = env steps, in a run of kind "transfer", and the agent is saved as
    <checkpoint_root>/transfer-<run id>.../agent.pt. PPO runs on the CPU (`device` auto means cpu here;
    an explicit cuda is refused).
    """
    import gymnasium as gym
    import torch

    from tarp_core.devices import describe_device, resolve_device
    from tarp_core.envs import get_suite
    from tarp_core.envs.members import make_transfer_env
    from tarp_core.rl.policy_transfer import is_policy_transfer
    from tarp_core.rl.ppo_transfer import KINDS, PPOTransfer
    from tarp_core.rl.transfer import Representation
    from tarp_core.runs.representation import resolve_representation

    if store is None:  # the run layer passes its store; no default store in the working directory
        raise TypeError("a transfer needs the experiment store")
    s = get_suite(suite)
    s.check_task(task)
    if isinstance(source, str) and is_policy_transfer(source):
        raise BadInput("policy-transfer finetunes a pretrained SAC actor (continuous actions); PPO transfer takes "
                       "an encoder (frozen or --finetune), scratch or oracle")
    if resolve_device(device).type != "cpu" and str(device) != "auto":
        raise BadInput(f"PPO transfers (discrete actions) run on the CPU in this version; --device {device} "
                       "is for SAC and SQIL transfers")
    torch.manual_seed(seed)  # a scratch encoder is drawn when the representation is resolved
    rep = source if isinstance(source, Representation) else resolve_representation(str(source), suite, finetune,
                                                                                    store, config=config)
    if getattr(rep, "actor", None) is not None:
        raise BadInput("PPO transfer cannot start from a pretrained SAC actor (policy-transfer)")
    if rep.kind not in KINDS:
        raise BadInput(f"PPO transfer cannot use a {rep.kind!r} representation ({rep.label}); "
                       f"accepted: an encoder (frozen or --finetune), scratch or oracle")
    observation = "state" if rep.kind == "oracle" else "pixels"
    episode_steps = config.get("episode_steps")
    env = make_transfer_env(suite, task, seed, distractors, observation, episode_steps, rep.env_options)
    eval_env = make_transfer_env(suite, task, seed + 10_000, distractors, observation, episode_steps, rep.env_options)
    try:
        if not isinstance(env.action_space, gym.spaces.Discrete):
            raise BadInput(f"PPO transfer needs discrete actions, but {suite} has {env.action_space}; "
                           f"use SAC transfer (tarp_core.rl.transfer) for continuous actions")
        repeat = rep.env_options["action_repeat"]
        source_name = source if isinstance(source, str) else rep.label
        config = dict(config, encoder=str(source_name), finetune=bool(finetune), distractors=distractors,
                      representation=rep.kind, action_repeat=repeat, learner="ppo", algo="ppo",
                      threads=torch.get_num_threads(), **describe_device(torch.device("cpu")))
        learner = PPOTransfer(rep, env, eval_env, config, seed)  # torch seeded, the env reset, the agent built
        with store.run(kind="transfer", method=rep.label, suite=suite, task=task, seed=seed, config=config,
                       parent_id=rep.parent_run) as run:
            agent = learner.train(run, checkpoint_folder(checkpoint_root, store, run.id), task=task,
                                  progress=progress)
            run.set_checkpoint(str(agent))
            run.add_artifact("checkpoint", str(agent))
            return run.id
    finally:
        env.close()
        eval_env.close()


def resume_runs(run_ids: Sequence[int], store, progress: ProgressFn = no_progress, *,
                checkpoint_root: Path, device: str = "cpu", env_workers: Optional[bool] = None) -> List[int]:
    """Continue killed or interrupted transfer runs from their last checkpoints, in the same runs.

    Runs of one (suite, task, representation, config) that stopped at the same step continue
    together as one batch; a run without a checkpoint starts again from step 0 (its rows are
    dropped first). Everything is checked before any run is touched: unknown, completed or live
    runs, PPO runs, and damaged or foreign checkpoints are refused in one line.
    """
    import json

    from tarp_core.checkpoint_identity import IDENTITY_KEY, check_identity, identity
    from tarp_core.devices import RUNTIME_KEYS
    from tarp_core.rl.transfer import RESUME_FILE, load_resume_state

    groups: Dict[tuple, Dict[int, int]] = {}
    plans = {}
    for run_id in run_ids:
        run = store.get_run(int(run_id))
        if run.kind != "transfer":
            raise BadInput(f"run {run.id} is a {run.kind} run, not a transfer")
        if run.status not in ("interrupted", "failed", "abandoned"):
            raise BadInput(f"run {run.id} is {run.status}; only interrupted, failed or abandoned transfers resume")
        config = dict(run.config)
        if config.get("algo") not in ("sac", "sqil"):
            raise BadInput(f"run {run.id} is a {config.get('algo')} transfer; only SAC and SQIL transfers resume")
        path = checkpoint_folder(checkpoint_root, store, run.id) / RESUME_FILE
        step = 0
        if path.exists():
            state = load_resume_state(path)
            check_identity(state.get(IDENTITY_KEY), identity(store, run.id, config), path)
            step = int(state["env_steps"])
        source = str(config["encoder"])
        if source.startswith("policy-transfer") and run.parent_id is not None:
            source = f"policy-transfer:{run.parent_id}"
        elif run.parent_id is not None and not Path(source).exists():
            source = str(run.parent_id)
        shared = {k: v for k, v in config.items() if k not in RUNTIME_KEYS}
        key = (run.suite, run.task, source, json.dumps(shared, sort_keys=True, default=str), step)
        groups.setdefault(key, {})[int(run.seed)] = run.id
        plans[key] = (run.suite, run.task, source, config)
    done = []
    for key, seeds in groups.items():
        suite, task, source, config = plans[key]
        imitation = None
        if config.get("algo") == "sqil":
            from tarp_core.rl.sqil import SQILDemos

            imitation = SQILDemos(config["demos"], config)
        finetune = bool(config.get("finetune")) and not source.startswith("policy-transfer")
        done += train_seeds(suite, task, source, config, sorted(seeds), finetune=finetune,
                            distractors=config.get("distractors", "images"), store=store, progress=progress,
                            checkpoint_root=checkpoint_root, imitation=imitation, device=device,
                            env_workers=env_workers, resume=seeds)
    return done
