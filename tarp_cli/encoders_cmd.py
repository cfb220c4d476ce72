"""`tarp encoders export | check`: tarp's encoders as TorchScript files, and encoder files checked against the
contract that --encoder takes (README, "Evaluate your own encoder")."""

import json
import os
from pathlib import Path

import typer

from tarp_cli.context import get_store
from tarp_core.errors import BadInput

encoders_app = typer.Typer(help="Export tarp's encoders as TorchScript files, and check an encoder file against "
                                "the contract --encoder takes.", no_args_is_help=True)


def register(app: typer.Typer) -> None:
    app.add_typer(encoders_app, name="encoders")


def _store_for(source: str):
    """The store, for a run id only: exporting a checkpoint file opens (and creates) no store."""
    return get_store() if source.isdigit() and not os.path.exists(source) else None


@encoders_app.command("export")
def export_command(
    source: str = typer.Argument(..., metavar="RUN", help="A pretrain run id (in --db) or an encoder checkpoint "
                                                          "file (encoder.pt)."),
    torchscript: Path = typer.Option(..., "--torchscript", help="The TorchScript file to write, e.g. tarp-bc.pt."),
    force: bool = typer.Option(False, "--force", help="Overwrite the file if it exists."),
    as_json: bool = typer.Option(False, "--json", help="Print the file, its checksum and contract as JSON."),
):
    """Write a tarp encoder as a TorchScript file that keeps the --encoder contract: float32 stacks in [0, 1]
    in, the encoder's features out, bit for bit (checked after writing). `tarp transfer --encoder FILE`
    then equals the transfer from the run, and the file loads anywhere with torch.jit.load."""
    from tarp_core.encoder_export import export_torchscript

    if torchscript.exists() and not force:
        raise BadInput(f"{torchscript} exists; pass --force to overwrite it")
    path = export_torchscript(source, torchscript, _store_for(source))
    _print(path, as_json, f"wrote {path}")


@encoders_app.command("check")
def check_command(
    encoder: str = typer.Argument(..., help="A TorchScript file, file:PATH or plugin:NAME."),
    as_json: bool = typer.Option(False, "--json", help="Print its checksum and contract as JSON."),
):
    """Load an external encoder as a transfer would and print what it takes and gives; exit 2, with the
    reason in one line, when it breaks the contract (attributes image_size, channels, frame_stack; features
    (N, D) of a float32 batch in [0, 1])."""
    from tarp_core.external_encoders import is_external

    if not is_external(encoder):
        raise BadInput(f"{encoder} is not a TorchScript file (torch.jit.save), file:PATH or plugin:NAME" +
                       ("" if os.path.exists(encoder) else ": no such file"))
    _print(encoder, as_json, f"{encoder} keeps the contract")


def _print(source, as_json: bool, headline: str) -> None:
    from tarp_core.external_encoders import identity, label, load_external

    spec = load_external(source).spec
    info = {"encoder": str(source), "label": label(source), **identity(source), **spec}
    if as_json:
        typer.echo(json.dumps(info))
        return
    typer.echo(headline)
    typer.echo(f"  takes {spec['frame_stack']} x {spec['channels']}-channel {spec['image_size']}x{spec['image_size']} "
                  f"frames, gives {spec['latent']} features")
    for key in ("encoder.sha256", "encoder.version"):
        if key in info:
            typer.echo(f"  {key.split('.')[1]} {info[key]}")
    typer.echo(f"  reports label it {info['label']}")
