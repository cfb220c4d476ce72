"""`tarp saliency`: input saliency maps of a frozen encoder, drawn over seeded frames (paper figure 6)."""

import json
from typing import List, Optional

import typer
from rich.console import Console
from rich.markup import escape

from tarp_cli.context import get_store
from tarp_cli.progress import rich_progress
from tarp_core.devices import DEVICE_HELP

console = Console()


def register(app: typer.Typer) -> None:
    app.command("saliency")(saliency_command)


def saliency_command(
    encoder: str = typer.Option(..., "--encoder",
                                help="A pretrain run id, an encoder checkpoint file, 'scratch' (random init), or "
                                     "your own: a TorchScript file (file:PATH) or plug-in (plugin:NAME), with --data."),
    data: Optional[List[str]] = typer.Option(
        None, "--data", help="Dataset files or folders to draw frames from (repeatable; default: the datasets "
                             "the encoder's pretrain run read). Give every encoder the same data and seed to "
                             "compare them on the same frames."),
    frames: int = typer.Option(8, "--frames", min=1, help="Number of frames (drawn with --seed)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the frame choice (and of the 'scratch' encoder)."),
    reduce: str = typer.Option("jacobian", "--reduce",
                               help="jacobian (the paper's saliency: the mean over latent dimensions of "
                                    "|d z_j / d pixel|), or the gradient of one number: l2 (the latent's norm) or "
                                    "sum (the sum of its entries), where dimensions' signs cancel."),
    out: Optional[str] = typer.Option(None, "--out", help="Folder for the PNG and the raw maps (.npz) "
                                                          "(default reports/saliency/)."),
    threads: int = typer.Option(1, "--threads", min=1, help="Torch threads (1: fast on a busy machine too)."),
    device: str = typer.Option("cpu", "--device", help=DEVICE_HELP),
    as_json: bool = typer.Option(False, "--json", help="Print the result as JSON."),
):
    """Draw where an encoder looks: the mean over its latent dimensions of the absolute gradient of each
    with respect to each input pixel, over the frames.

    Recorded as a probe run (config target saliency) with the PNG and the maps as artifacts; lay methods
    side by side with: tarp report --plot saliency.
    """
    from tarp_core.analysis.saliency import REDUCTIONS
    from tarp_core.devices import resolve_device
    from tarp_core.errors import unknown
    from tarp_core.runs import saliency

    resolve_device(device)  # a missing GPU is refused before anything starts

    if reduce not in REDUCTIONS:
        raise unknown("saliency reduction", reduce, REDUCTIONS)
    spec = saliency.SaliencySpec(encoder, data=tuple(data or ()), frames=frames, seed=seed, reduce=reduce,
                                 out=out or saliency.DEFAULT_OUT, threads=threads, device=device)
    store = get_store()
    with rich_progress("frames") as progress:
        result = saliency.run(spec, store, progress).result
    if as_json:
        typer.echo(json.dumps(result, indent=2))
        return
    console.print(f"saliency run {result['run_id']}: {result['method']} (encoder {escape(result['encoder'])}) "
                  f"on {len(result['frames'])} frames, mean |gradient| {result['mean_abs_grad']:.3g}",
                  highlight=False)
    console.print(f"  image: {escape(result['png'])}", highlight=False)
    console.print(f"  maps:  {escape(result['maps'])}", highlight=False)
    console.print("lay methods side by side with: tarp report --plot saliency", highlight=False)
