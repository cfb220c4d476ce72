"""The store runs of a transfer's learners, for a learner config already resolved (tarp_core.runs.transfer
resolves it from a TransferSpec; benchmarks call these directly):

    train_seeds(...)   SAC or SQIL, one batch member per seed, each seed's run opened (or reopened) here
    train_ppo(...)     PPO, one seed (a new run, or one it continues)
    resume_runs(...)   interrupted transfer runs, in the batches plan_resume(...) groups them into (one config,
                       step and batch size; a PPO run is a batch of its own); resume_batch(...) continues one

Each resolves the representation and its env options (tarp_core.runs.transfer.representation) unless handed
one, builds the envs (tarp_core.envs.members), opens the runs, hands both to the learner
(tarp_core.rl.offpolicy.SACTransfer, tarp_core.rl.onpolicy.PPOTransfer) and records each run's
end and agent file.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Dict, List, Optional, Sequence

from tarp_core.encoder_sources import finetunes, is_policy_transfer, policy_transfer_of
from tarp_core.errors import BadInput
from tarp_core.progress import ProgressFn, no_progress
from tarp_core.runs.spec import distinct_ids


def run_config(config: Dict, source: str, finetune: bool, distractors: str, algo: str, rep=None) -> Dict:
    """What a transfer's run records, assembled in this one place (the spec side, `--dry-run` and the
    learners call it): the learner's `config`, the representation as named (`encoder`, `finetune`) and,
    once resolved (`rep`), its kind and action repeat, the distractors and the learner (`algo`). Its key is
    computed from it less what tarp_core.store.keys derives (the resolved entries) or reads at run time
    (device, threads: the learners add them)."""
    recorded = dict(config, encoder=str(source), finetune=finetunes(str(source), finetune), distractors=distractors)
    if rep is not None:
        recorded.update(representation=rep.kind, action_repeat=rep.env_options.get("action_repeat"))
    recorded["algo"] = algo
    if algo == "ppo":
        recorded["learner"] = "ppo"
    return recorded


def checkpoint_folder(root: Path, store, run_id: int) -> Path:
    """`transfer-<run id>-<store uid prefix>`: run ids restart in every store, folders must not."""
    from tarp_core.checkpoint_identity import store_uid

    uid = store_uid(store)
    return Path(root) / (f"transfer-{run_id}-{uid[:8]}" if uid else f"transfer-{run_id}")


def train_seeds(suite: str, task: str, source: str, config: Dict, seeds: Sequence[int], finetune: bool = False,
                distractors: str = "images", store=None, progress: ProgressFn = no_progress, *,
                checkpoint_root: Path, imitation=None, device: str = "cpu",
                env_workers: Optional[bool] = None, resume: Optional[Dict[int, int]] = None,
                representation=None) -> List[int]:
    """Train SAC on `task` with the representation named by `source`, one batch member per seed; returns
    the run ids in the order of `seeds`. `representation` is that of `source` when already resolved
    (by `check`; members copy or redraw its encoder, a frozen one is shared), else it is resolved here.

    `config` is the learner's (tarp_core.config.sac_config or sqil_config, with `env.*` keys); the
    learning curves go to the store as metric "eval/return" at step = env steps. `imitation`
    (tarp_core.rl.sqil.SQILDemos) turns SAC into SQIL. `env_workers` puts each seed's envs in a worker
    process (default: when there are several seeds; for one seed a worker measured no faster, as
    in-process rendering uses llvmpipe's threads: docs/results.md, "The heavy paths"). `resume` maps
    seeds to the runs they continue (see `resume_runs`).
    """
    import torch

    from tarp_core.devices import describe_device, resolve_device
    from tarp_core.envs import get_suite
    from tarp_core.envs.members import EnvSpec, MemberEnvs
    from tarp_core.data.offline import register_datasets
    from tarp_core.rl.offpolicy import SACTransfer
    from tarp_core.runs.transfer import policy_source
    from tarp_core.runs.transfer.features import standardise
    from tarp_core.runs.transfer.representation import resolve_representation

    if store is None:  # the run layer passes its store; no default store in the working directory
        raise TypeError("a transfer needs the experiment store")
    seeds = distinct_ids(seeds)
    resume = dict(resume or {})
    s = get_suite(suite)
    s.check_task(task)
    torch_device = resolve_device(device)
    rep = representation or resolve_representation(source, suite, finetune, store, config=config)
    rep = standardise(rep, config, store, s, progress)  # a frozen encoder's features, as its protocol says
    if rep.kind == "trained" and rep.encoder is None:  # policy-transfer before its policy was pretrained
        raise policy_source.no_policy(suite, config)
    if imitation is not None:
        if rep.actor is not None:
            raise BadInput("SQIL learns its own policy; policy-transfer (a pretrained SAC actor) is for --algo sac")
        # read and check them, and register them, before any run starts
        imitation.prepare(suite, task, rep.env_options, channels=s.channels)
    demo_ids = register_datasets(store, imitation.paths) if imitation is not None else []
    observation = "state" if rep.kind == "oracle" else "pixels"
    episode_steps = config.get("episode_steps")
    config = run_config(config, source, finetune, distractors, "sac" if imitation is None else "sqil", rep)
    config.update(imitation.recorded_config(demo_ids) if imitation is not None else {})  # its demos
    config.update(describe_device(torch_device), threads=torch.get_num_threads(), seed_batch=len(seeds))

    specs = [EnvSpec(suite, task, seed, distractors, observation, episode_steps, rep.env_options) for seed in seeds]
    eval_steps = config.get("eval_episode_steps") or episode_steps
    eval_specs = [EnvSpec(suite, task, seed + 10_000, distractors, observation, eval_steps, rep.env_options)
                  for seed in seeds]
    gpu = torch_device.index or 0 if torch_device.type == "cuda" else None
    with MemberEnvs(specs, eval_specs, workers=len(seeds) > 1 if env_workers is None else env_workers,
                    gpu=gpu) as envs:
        batch = SACTransfer(rep, envs, config, seeds, torch_device, imitation)  # refuses before any run opens
        dataset_ids = list(demo_ids) + _features_data_ids(store, config)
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


def _features_data_ids(store, config: Dict) -> List[int]:
    """The store ids of --features-data's files (a run records them: they are part of its key)."""
    from tarp_core.data.offline import register_datasets

    return register_datasets(store, config["features.data"]) if config.get("features.data") else []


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
    from tarp_core.rl.resume_state import RESUME_FILE

    run.set_checkpoint(str(agent))
    run.add_artifact("checkpoint", str(agent))
    (Path(folder) / RESUME_FILE).unlink(missing_ok=True)
    run.finish("completed")


def train_ppo(suite: str, task: str, source, config: Dict, seed: int = 0, finetune: bool = False,
              distractors: str = "none", store=None, progress: ProgressFn = no_progress, *,
              checkpoint_root: Path, device: str = "cpu", resume: Optional[int] = None) -> int:
    """Train PPO on `task` with the representation named by `source` (or already resolved, a
    tarp_core.rl.representation.Representation); returns the run id. `resume` is the id of the run of
    this seed it continues (from its checkpoint, in the same run), else a new run opens.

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
    from tarp_core.rl.onpolicy import KINDS, PPOTransfer
    from tarp_core.rl.representation import Representation
    from tarp_core.runs.transfer import policy_source
    from tarp_core.runs.transfer.features import standardise
    from tarp_core.runs.transfer.representation import resolve_representation

    if store is None:  # the run layer passes its store; no default store in the working directory
        raise TypeError("a transfer needs the experiment store")
    s = get_suite(suite)
    s.check_task(task)
    if resolve_device(device).type != "cpu" and str(device) != "auto":
        raise BadInput(f"PPO transfers (discrete actions) run on the CPU in this version; --device {device} "
                       "is for SAC and SQIL transfers")
    torch.manual_seed(seed)  # a scratch encoder is drawn when the representation is resolved
    rep = source if isinstance(source, Representation) else resolve_representation(str(source), suite, finetune,
                                                                                    store, config=config)
    rep = standardise(rep, config, store, s, progress)  # a frozen encoder's features, as its protocol says
    if rep.kind == "trained" and rep.encoder is None:  # policy-transfer before its policy was pretrained
        raise policy_source.no_policy(suite, config)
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
                           f"use SAC transfer (tarp_core.rl.offpolicy) for continuous actions")
        config = run_config(config, source if isinstance(source, str) else rep.label, finetune, distractors, "ppo",
                            rep)
        config.update(threads=torch.get_num_threads(), **describe_device(torch.device("cpu")))
        learner = PPOTransfer(rep, env, eval_env, config, seed)  # torch seeded, the env reset, the agent built
        resumed = {seed: resume} if resume is not None else {}
        run = _open_runs(store, rep, config, [seed], resumed, _features_data_ids(store, config), suite, task)[0]
        with run:
            folder = checkpoint_folder(checkpoint_root, store, run.id)
            _finish(run, folder, learner.train(run, folder, task=task, progress=progress, resumed=bool(resumed)))
            return run.id
    finally:
        env.close()
        eval_env.close()


@dataclasses.dataclass(frozen=True)
class ResumeBatch:
    """Runs that continue together as one batch: one (suite, task, representation, config), stopped at one
    step, and trained in batches of one size (`seed_batch`)."""
    suite: str
    task: str
    source: str
    config: Dict
    runs: Dict[int, int]  # seed -> the run it continues


def plan_resume(run_ids: Sequence[int], store, checkpoint_root: Path) -> List[ResumeBatch]:
    """The batches `run_ids` continue in, everything checked before any run is touched: unknown, completed
    or live runs and damaged or foreign checkpoints are refused in one line.

    Runs of one (suite, task, representation, config) that stopped at the same step continue together,
    in batches of the size they trained in (their `seed_batch`), in seed order: a seed's numbers depend on
    its batch's size in the last bits (a scratch encoder's batched convolutions), so the runs of one
    transfer resumed together reach the rows of the uninterrupted transfer. A run without a checkpoint
    starts again from step 0 (its rows are dropped first).
    """
    import json

    from tarp_core.checkpoint_identity import identity
    from tarp_core.devices import RUNTIME_KEYS
    from tarp_core.rl.resume_state import saved_state
    from tarp_core.store.keys import with_legacy_values

    groups: Dict[tuple, Dict[int, int]] = {}
    plans = {}
    for run_id in run_ids:
        run = store.get_run(int(run_id))
        if run.kind != "transfer":
            raise BadInput(f"run {run.id} is a {run.kind} run, not a transfer")
        if run.status not in ("interrupted", "failed", "abandoned"):
            raise BadInput(f"run {run.id} is {run.status}; only interrupted, failed or abandoned transfers resume")
        config = dict(run.config)
        if config.get("algo") not in ("sac", "sqil", "ppo"):
            raise BadInput(f"run {run.id} is a {config.get('algo')} transfer; only SAC, SQIL and PPO transfers resume")
        state = saved_state(checkpoint_folder(checkpoint_root, store, run.id), identity(store, run.id, config))
        step = 0 if state is None else int(state["env_steps"])
        source = str(config["encoder"])
        if is_policy_transfer(source) and run.parent_id is not None:
            source = policy_transfer_of(run.parent_id)
        elif run.parent_id is not None and not Path(source).exists():
            source = str(run.parent_id)
        shared = {k: v for k, v in config.items() if k not in RUNTIME_KEYS}
        size = max(1, int(config.get("seed_batch") or 1))
        key = (run.suite, run.task, source, json.dumps(shared, sort_keys=True, default=str), step, size)
        groups.setdefault(key, {})[int(run.seed)] = run.id
        plans[key] = (run.suite, run.task, source, with_legacy_values("transfer", config))  # a run from before
        # an entry existed continues at the value it had
    batches = []
    for key, runs in groups.items():
        suite, task, source, config = plans[key]
        seeds, size = sorted(runs), key[-1]
        for first in range(0, len(seeds), size):
            batches.append(ResumeBatch(suite, task, source, config,
                                       {seed: runs[seed] for seed in seeds[first:first + size]}))
    return batches


def resume_batch(batch: ResumeBatch, store, progress: ProgressFn = no_progress, *, checkpoint_root: Path,
                 device: str = "cpu", env_workers: Optional[bool] = None) -> List[int]:
    """Continue one planned batch (see `plan_resume`) from its checkpoints, in the same runs."""
    finetune = bool(batch.config.get("finetune")) and not is_policy_transfer(batch.source)  # its recorded
    # finetune is policy-transfer's own (encoder_sources.finetunes); the representation takes the one asked
    if batch.config.get("algo") == "ppo":
        return [train_ppo(batch.suite, batch.task, batch.source, batch.config, seed=seed, finetune=finetune,
                          distractors=batch.config.get("distractors", "none"), store=store, progress=progress,
                          checkpoint_root=checkpoint_root, device=device, resume=run_id)
                for seed, run_id in sorted(batch.runs.items())]
    imitation = None
    if batch.config.get("algo") == "sqil":
        from tarp_core.rl.sqil import SQILDemos

        imitation = SQILDemos(batch.config["demos"], batch.config)
    return train_seeds(batch.suite, batch.task, batch.source, batch.config, sorted(batch.runs), finetune=finetune,
                       distractors=batch.config.get("distractors", "images"), store=store, progress=progress,
                       checkpoint_root=checkpoint_root, imitation=imitation, device=device,
                       env_workers=env_workers, resume=batch.runs)


def resume_runs(run_ids: Sequence[int], store, progress: ProgressFn = no_progress, *,
                checkpoint_root: Path, device: str = "cpu", env_workers: Optional[bool] = None,
                batches: Optional[List[ResumeBatch]] = None) -> List[int]:
    """Continue killed or interrupted transfer runs from their last checkpoints, in the same runs, one
    planned batch after another (`batches`, plan_resume's when not given; tarp_core.runs.transfer.lanes puts
    them side by side)."""
    done = []
    for batch in plan_resume(run_ids, store, checkpoint_root) if batches is None else batches:
        done += resume_batch(batch, store, progress, checkpoint_root=checkpoint_root, device=device,
                             env_workers=env_workers)
    return done
