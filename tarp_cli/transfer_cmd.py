"""`tarp transfer`: downstream SAC (or SQIL from expert demonstrations; PPO on discrete suites) on a target
task with a pretrained, scratch or oracle representation, or the policy-transfer baseline."""

import json
import os
from typing import List, Optional

import typer

from tarp_cli.context import get_store
from tarp_cli.progress import console, rich_progress
from tarp_core.devices import DEVICE_HELP
from tarp_core.errors import BadInput

DEFAULT_THREADS = 1


def register(app: typer.Typer) -> None:
    app.command("transfer")(transfer)


def parse_seeds(text: str, option: str = "--seeds") -> List[int]:
    from tarp_core.runs.spec import distinct_ids

    try:
        seeds = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise BadInput(f"{option} expects comma-separated integers, got {text!r}") from None
    return distinct_ids(seeds, option)


def transfer(
    env: str = typer.Option("dmc", "--env", help="Task suite."),
    task: Optional[str] = typer.Option(None, "--task", help="Target task (default: the suite's first target task)."),
    encoder: Optional[str] = typer.Option(None, "--encoder",
                                help="A pretrain run id, an encoder checkpoint file, 'scratch' (random init, "
                                     "trained end to end), 'oracle' (the true low-dimensional state) or "
                                     "'policy-transfer[:<run id>]' (SAC, or PPO on discrete actions, finetunes a "
                                     "BC policy pretrained on all pretraining tasks: the latest policy-bc run in "
                                     "the store that fits, or the "
                                     "one named; pretrained first when there is none), or your own encoder: "
                                     "a TorchScript file (file:PATH) or an installed plug-in (plugin:NAME), "
                                     "see README, 'Evaluate your own encoder'."),
    steps: Optional[int] = typer.Option(None, "--steps", help="Environment steps (agent steps x action repeat)."),
    seeds: str = typer.Option("0", "--seeds", help="Comma-separated seeds; one run per seed. The seeds of a lane "
                                                   "(--lanes) train together as members of one batched SAC, each env "
                                                   "in its own worker process."),
    lanes: Optional[int] = typer.Option(None, "--lanes", min=1,
                                        help="Processes side by side, each training its share of the seeds as one "
                                             "batch. Default: on a CPU one per seed up to the free cores (two "
                                             "single-seed processes beat one batch of both: docs/results.md), on "
                                             "a GPU 1. With --resume: the batches side by side."),
    seed_batch: Optional[int] = typer.Option(None, "--seed-batch", min=1,
                                             help="At most this many seeds per process (default: all); 1 trains "
                                                  "them one after another, each env in this process."),
    finetune: bool = typer.Option(False, "--finetune", help="Train the pretrained encoder with the critic's gradient."),
    features: Optional[str] = typer.Option(None, "--features",
                                           help="How a frozen encoder's features reach the learner: standardised "
                                                "(the default: each dimension's mean and std over a seeded sample "
                                                "of 10,000 of the encoder's own pretraining frames) or raw (as the "
                                                "encoder gives them, the paper's code)."),
    features_data: List[str] = typer.Option([], "--features-data",
                                            help="Dataset files or folders the standardised statistics are drawn "
                                                 "from, for an encoder whose pretraining data this store does not "
                                                 "hold (never a target task's; repeatable)."),
    size: str = typer.Option("small", "--size", help="Network size preset: small (256-wide MLPs, fits 2 CPU cores) "
                                                     "or paper (appendix D: 1024-wide, batch 256)."),
    distractors: str = typer.Option("images", "--distractors", help="images | davis:<dir> | noise | none"),
    set_: List[str] = typer.Option([], "--set", help="Override a hyperparameter, key=value (repeatable)."),
    threads: int = typer.Option(DEFAULT_THREADS, "--threads", min=1,
                                help="Torch threads of the learner. The default (1) leaves the other core to the "
                                     "envs and keeps a run fast when other jobs share the machine; 2 can help on an "
                                     "idle machine (docs/results.md)."),
    device: str = typer.Option("auto", "--device", help=DEVICE_HELP),
    resume: Optional[str] = typer.Option(None, "--resume",
                                         help="Continue killed or interrupted transfer runs (comma-separated run "
                                              "ids) from their last checkpoints, in the same runs; their settings "
                                              "come from the store, so give no other run options but "
                                              "--lanes. They continue in the batches they trained in."),
    algo: Optional[str] = typer.Option(None, "--algo",
                                       help="sac (RL from the task reward) or sqil (soft Q imitation of expert "
                                            "demonstrations: demo steps reward 1, the agent's own 0; the task "
                                            "return is only evaluated). Default: sac, or PPO on suites with "
                                            "discrete actions."),
    demos: Optional[str] = typer.Option(None, "--demos",
                                        help="SQIL's demonstrations: a dataset file of the target task (default: "
                                             "the store's newest expert dataset of it, from `tarp collect --tasks "
                                             "<task> --policy expert --supervision demonstrations`)."),
    dry_run: bool = typer.Option(False, "--dry-run",
                                 help="Check the spec as a run would, print each seed's key, the config its run "
                                      "would record and what the store holds of it, and record nothing."),
    as_json: bool = typer.Option(False, "--json", help="Print the run ids and final returns as JSON."),
):
    """Train SAC (PPO on suites with discrete actions, SQIL with --algo sqil) on the target task; the learning
    curve (env steps vs eval return) goes into the store. Runs checkpoint at every evaluation and continue
    after a kill with --resume."""
    import torch

    from tarp_core.devices import resolve_device
    from tarp_core.runs import transfer as transfer_run

    resolve_device(device)  # a missing GPU is refused before anything starts
    torch.set_num_threads(threads)
    if resume is not None:
        run_ids = parse_seeds(resume, "--resume")
        store = get_store()
        from tarp_core.runs.transfer.lanes import resume_in_lanes

        with rich_progress("env steps") as progress:
            done = resume_in_lanes(run_ids, store, os.getcwd(), lanes, progress=progress, device=device)
        return _print_results(store, done, as_json)
    if encoder is None:
        raise BadInput("--encoder is required (a pretrain run id, a checkpoint file, scratch, oracle or "
                       "policy-transfer), unless --resume names runs to continue")

    from tarp_core.hyperparameters import parse_overrides

    overrides = parse_overrides(set_)
    if steps is not None:
        overrides["steps"] = steps
    spec = transfer_run.TransferSpec(env, encoder, task=task, seeds=tuple(parse_seeds(seeds)), algo=algo, size=size,
                                     finetune=finetune, distractors=distractors, overrides=overrides,
                                     demos=() if demos is None else (demos,), seed_batch=seed_batch, device=device,
                                     features=features, features_data=tuple(features_data))
    if dry_run:
        from tarp_cli.context import dry_run_store
        from tarp_cli.dry_run import print_dry_run

        return print_dry_run(transfer_run.dry_run(spec, dry_run_store()), as_json)
    from tarp_core.runs.transfer.lanes import default_lanes, run_in_lanes

    store = get_store()
    checked = transfer_run.check(spec, store)  # refused before any run starts and before the progress bars
    with rich_progress("env steps") as progress:
        outcomes = run_in_lanes(spec, store, lanes or default_lanes(spec), progress, checked)
    _print_results(store, [o.run_id for o in outcomes], as_json)


def _print_results(store, run_ids, as_json: bool) -> None:
    results = []
    for run_id in run_ids:
        series = store.metric_series([run_id], "eval/return")[run_id]
        results.append({"run_id": run_id, "seed": store.get_run(run_id).seed, "final_return": float(series[1][-1])})
    if as_json:
        typer.echo(json.dumps(results, indent=2))
    else:
        for r in results:
            console.print(f"run {r['run_id']} (seed {r['seed']}): final eval return {r['final_return']:.1f}")
        console.print("see the curves with: tarp report --plot transfer")
