"""`tarp pretrain`: train an image encoder on offline multi-task data with one objective."""

import json
from typing import Dict, List, Optional

import typer
from rich.console import Console
from rich.markup import escape

from tarp_cli.context import get_store
from tarp_cli.progress import rich_progress
from tarp_core.devices import DEVICE_HELP

console = Console()  # the summary goes to stdout; progress bars draw on stderr


def register(app: typer.Typer) -> None:
    # The default --help is replaced by one that lists the methods and, after `--method X` (and
    # `--env S`), X's hyperparameters with their values on suite S.
    app.command("pretrain", context_settings={"help_option_names": []})(pretrain_command)


def _help(ctx: typer.Context, value: bool):
    """Eager, like --method and --env before it on the command line: so both are known here."""
    if not value or ctx.resilient_parsing:
        return
    from tarp_core.objectives import OBJECTIVES

    method = ctx.params.get("method")
    if not method:  # the registry's names: built-ins and installed plug-ins (tarp.objectives)
        lines = [f"Methods: {', '.join(sorted(OBJECTIVES))}"]
    else:  # resolved before anything is printed: an unknown method or env is only its one-line error
        from tarp_core.config import PRETRAIN
        from tarp_core.objectives import check_method, pretrain_config
        from tarp_core.envs import get_suite

        env = ctx.params.get("env")
        suite = get_suite(env).name if env else "dmc"
        config = pretrain_config(method, suite)
        table = {**PRETRAIN, **check_method(method).hyperparameter_table()}
        lines = [f"Hyperparameters of {method} on {suite} (defaults; override with --set key=value"
                 f"{'' if env else '; --env S before --help shows those of suite S'}):"]
        shown = {key: f"{key} = {value!r}" for key, value in config.items() if key not in ("method", "suite")}
        width = max(map(len, shown.values()))
        for key, text in shown.items():  # each with what it accepts and, where declared, what it means
            declaration = table[key]
            meaning = f": {declaration.help}" if declaration.help else ""
            lines.append(f"  {text.ljust(width)}  {declaration.describe()}{meaning}")
    typer.echo(ctx.get_help())
    typer.echo("\n" + "\n".join(lines))
    raise typer.Exit()


def pretrain_command(
    method: str = typer.Option(..., "--method", is_eager=True,
                               help="Pretraining objective (see `tarp pretrain --method X --help` for its "
                                    "hyperparameters)."),
    show_help: bool = typer.Option(False, "--help", is_eager=True, callback=_help, expose_value=False,
                                   help="Show this message (after --method X: with X's hyperparameters) and exit."),
    env: Optional[str] = typer.Option(
        None, "--env", is_eager=True, help="Task suite, e.g. dmc (default: the suite of the datasets found in datasets/, "
                            "dmc when there is none)."),
    data: Optional[List[str]] = typer.Option(
        None, "--data", help="Dataset files or folders of them (repeatable; default: the files in datasets/<suite>/ "
                             "whose task attribute is a pretrain task, expert-policy ones preferred)."),
    steps: Optional[int] = typer.Option(None, "--steps", min=1, help="Gradient steps (default: the preset's)."),
    seed: Optional[int] = typer.Option(None, "--seed", help="Seed of initialisation, sampling and augmentation."),
    overrides: Optional[List[str]] = typer.Option(
        None, "--set", help="Override a hyperparameter, key=value (repeatable), e.g. --set lr=3e-4."),
    out: Optional[str] = typer.Option(
        None, "--out", help="Checkpoint folder (default checkpoints/pretrain-<run id>/). A folder holding the "
                            "checkpoint of an unfinished run of this store with the same settings continues that run; "
                            "one holding any other run's files is refused."),
    allow_target_data: bool = typer.Option(
        False, "--allow-target-data", help="Pretrain on data of the suite's target tasks too (refused otherwise: "
                                           "the comparison needs the target task outside the pretraining data); "
                                           "recorded in the run's config."),
    threads: Optional[int] = typer.Option(None, "--threads", min=1,
                                          help="Torch threads (default 1: two wait on each other whenever another "
                                               "job holds a core; docs/results.md)."),
    device: Optional[str] = typer.Option(None, "--device", help=DEVICE_HELP + " (default cpu)."),
    dry_run: bool = typer.Option(False, "--dry-run",
                                 help="Check the data and settings as a run would, print the config the run would "
                                      "record, its key and what the store holds of it, and record nothing."),
    as_json: bool = typer.Option(False, "--json", help="Print the result as JSON."),
):
    """Pretrain an image encoder on offline data and record it as a pretrain run.

    Batches come from the datasets in memory; metrics go to the store (--db) every log_every steps, the full training state to the checkpoint folder every checkpoint_every steps, and the encoder to <folder>/encoder.pt at the end. Transfer it with: tarp transfer --encoder <run id>.
    """
    from tarp_core.hyperparameters import parse_overrides
    from tarp_core.envs import get_suite
    from tarp_core.objectives import check_method
    from tarp_core.runs import pretrain

    check_method(method)
    if device is not None:
        from tarp_core.devices import resolve_device

        resolve_device(device)  # a missing GPU is refused before anything is read
    if env is not None:
        get_suite(env)  # an unknown env is refused before anything is read
    values: Dict = parse_overrides(overrides or [])
    if steps is not None:
        values["steps"] = steps
    if seed is not None:
        values["seed"] = seed
    if allow_target_data:
        values["allow_target_data"] = True
    if threads is not None:
        values["threads"] = threads
    if device is not None:
        values["device"] = device
    spec = pretrain.PretrainSpec(method, suite=env, data=tuple(data or ()), overrides=values, out=out)
    if dry_run:
        from tarp_cli.context import dry_run_store
        from tarp_cli.dry_run import print_dry_run

        return print_dry_run([pretrain.dry_run(spec, dry_run_store())], as_json)

    try:
        with rich_progress("steps") as progress:
            result = pretrain.run(spec, get_store(), progress).result
    except KeyboardInterrupt as err:
        for note in getattr(err, "__notes__", []):
            console.print(escape(note), highlight=False)
        raise

    if as_json:
        typer.echo(json.dumps(result, indent=2))
        return
    suite = get_suite(result["suite"])
    resumed = " (resumed from its checkpoint)" if result.get("resumed") else ""
    console.print(f"pretrain run {result['run_id']}{resumed}: {method} on {suite.name} ({', '.join(result['tasks'])}), "
                  f"{result['steps']} steps on {result['dataset_steps']} dataset steps from "
                  f"{len(result['datasets'])} files", highlight=False)
    metrics = {k: v for k, v in result["metrics"].items() if k != "samples_per_s"}
    console.print("  " + "  ".join(f"{k} {v:.4g}" for k, v in metrics.items()), highlight=False)
    if result.get("validation"):
        console.print(f"  held out ({result['validation_episodes']} episodes): "
                      + "  ".join(f"{k} {v:.4g}" for k, v in result["validation"].items()), highlight=False)
    console.print(f"encoder checkpoint: {escape(result['checkpoint'])}", highlight=False)
    env_settings = "".join(f" --set env.{k}={result[k]}" for k in ("image_size", "frame_stack")
                           if k in result and result[k] != getattr(suite, k))  # data collected with --set
    console.print(f"next: tarp transfer --env {suite.name} --task {suite.target_tasks[0]} --encoder "
                  f"{result['run_id']}{env_settings}", highlight=False, soft_wrap=True)  # one line to copy
