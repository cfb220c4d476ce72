"""`tarp probe`: train a probing network on a frozen encoder's features (paper figure 7a-b)."""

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
    app.command("probe")(probe_command)


def probe_command(
    encoder: str = typer.Option(..., "--encoder",
                                help="A pretrain run id, an encoder checkpoint file, 'scratch' (a randomly "
                                     "initialised encoder, the lower reference), or your own encoder: a "
                                     "TorchScript file (file:PATH) or plug-in (plugin:NAME), with --data."),
    target: str = typer.Option(..., "--target",
                               help="state (regress infos/state; MSE normalised per dimension, 1.0 = predicting "
                                    "the mean) or background (classify infos/background_id; accuracy and chance)."),
    data: Optional[List[str]] = typer.Option(
        None, "--data", help="Dataset files or folders of them (repeatable; default: the datasets the encoder's "
                             "pretrain run read; needed for 'scratch' unless datasets/<suite>/ holds them)."),
    steps: Optional[int] = typer.Option(None, "--steps", min=1, help="Probe training steps (default 2000)."),
    seed: Optional[int] = typer.Option(None, "--seed", help="Seed of the episode split, probe init and batches "
                                                            "(and of the 'scratch' encoder)."),
    overrides: Optional[List[str]] = typer.Option(
        None, "--set", help="Override a probe hyperparameter, key=value (repeatable): steps, batch_size, lr, "
                            "hidden, layers, held_out (fraction of episodes), log_every, seed."),
    threads: int = typer.Option(1, "--threads", min=1, help="Torch threads (1: fast on a busy machine too)."),
    device: str = typer.Option("cpu", "--device", help=DEVICE_HELP),
    as_json: bool = typer.Option(False, "--json", help="Print the result as JSON."),
):
    """Probe what a frozen encoder represents: train an MLP on its features of the training episodes and
    score it on held-out episodes. The probe is a run of kind probe in the store (parent: the encoder's
    pretrain run); compare methods with: tarp report --plot probe.
    """
    from tarp_core.analysis.probe import probe_config
    from tarp_core.hyperparameters import parse_overrides
    from tarp_core.devices import resolve_device
    from tarp_core.runs import probe

    resolve_device(device)  # a missing GPU is refused before anything starts

    values: Dict = parse_overrides(overrides or [])
    if steps is not None:
        values["steps"] = steps
    if seed is not None:
        values["seed"] = seed
    probe_config(target, values)  # an unknown target or hyperparameter is refused before anything is read
    spec = probe.ProbeSpec(encoder, target, data=tuple(data or ()), overrides=values, threads=threads, device=device)
    store = get_store()
    with rich_progress("steps") as progress:
        result = probe.run(spec, store, progress).result

    if as_json:
        typer.echo(json.dumps(result, indent=2))
        return
    m = result["metrics"]
    console.print(f"probe run {result['run_id']}: {target} of {result['method']} (encoder "
                  f"{escape(result['encoder'])}) on {result['train_frames']} train / {result['held_out_frames']} "
                  f"held-out frames ({result['train_episodes']} / {result['held_out_episodes']} episodes)",
                  highlight=False)
    if target == "state":
        dims = sorted((k for k in m if k.startswith("probe/state_mse/")), key=lambda k: int(k.rsplit("/", 1)[1]))
        console.print(f"  held-out state MSE (normalised per dimension) {m['probe/state_mse']:.4g}; train "
                      f"{m['probe/state_mse_train']:.4g}", highlight=False)
        console.print("  per dimension: " + " ".join(f"{m[k]:.3g}" for k in dims), highlight=False)
    else:
        console.print(f"  held-out background accuracy {m['probe/background_accuracy']:.4g} (chance "
                      f"{m['probe/background_chance']:.4g}, {int(m['probe/background_classes'])} backgrounds, "
                      f"{m['probe/background_seen']:.0%} of held-out frames on backgrounds seen in training); "
                      f"train {m['probe/background_accuracy_train']:.4g}", highlight=False)
    console.print("compare methods with: tarp report --plot probe", highlight=False)
