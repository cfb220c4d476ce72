"""The `tarp` command: global options, subcommand registration and exit codes.

Exit codes: 0 success, 2 bad input (one line, no traceback unless --verbose), 1 failure.
"""

import signal
import sys
from typing import Optional

import typer

from tarp_cli.context import db_url_from_env, state
from tarp_core.errors import BadInput
from tarp_core.memory import keep_freed_memory


class TarpTyper(typer.Typer):
    """A Typer app that turns tarp's exceptions into one-line messages and exit codes."""

    def __call__(self, *args, **kwargs):
        signal.signal(signal.SIGTERM, _terminate)
        if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
            # A command started in the background by a script (`nohup tarp ... &`) inherits SIGINT
            # ignored; `kill -INT` must still stop it cleanly, its runs recorded as interrupted.
            signal.signal(signal.SIGINT, signal.default_int_handler)
        try:
            return super().__call__(*args, standalone_mode=False, **kwargs)
        except SystemExit:
            raise
        except BadInput as err:
            _fail(err, code=2)
        except KeyboardInterrupt:
            typer.echo("interrupted", err=True)
            sys.exit(130)
        except (typer.Exit, typer.Abort) as err:
            if isinstance(err, typer.Abort):
                typer.echo("aborted", err=True)
            sys.exit(getattr(err, "exit_code", 1))
        except Exception as err:  # noqa: BLE001 - the top level reports every failure
            from typer import _click as click

            if isinstance(err, click.exceptions.ClickException):  # usage errors: click's own message, exit 2
                err.show()
                sys.exit(err.exit_code)
            damaged = _damaged_store(err)
            _fail(damaged or err, code=2 if damaged else 1)


def _terminate(signum, frame):
    """SIGTERM (e.g. from `timeout` or a scheduler) ends the command like Ctrl-C: runs are recorded as
    interrupted and partial files are kept for --resume."""
    raise KeyboardInterrupt


def _damaged_store(err: Exception):
    """A BadInput for a store file whose pages are damaged (SQLite: "database disk image is malformed", "file
    is not a database"), which SQLAlchemy reports with the whole statement; None for any other failure."""
    from sqlalchemy.exc import DatabaseError

    if not isinstance(err, DatabaseError) or type(err.orig).__name__ != "DatabaseError":
        return None
    from tarp_core.store.engine import display_url

    reason = str(err.orig).splitlines()[0]
    return BadInput(f"store {display_url(state.db_url)} is damaged ({reason}); restore it from a copy (`tarp runs "
                    "backup` makes one) or start another")


def _fail(err: Exception, code: int):
    if state.verbose:
        import traceback

        traceback.print_exception(err)
    prefix = "error" if code == 2 else "failed"
    typer.echo(f"{prefix}: {err}", err=True)
    sys.exit(code)


app = TarpTyper(
    help="tarp: which image representations make RL efficient in visually cluttered scenes?\n\n"
    "Pipeline: collect -> pretrain -> transfer -> probe -> report; every step is a run in one store.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)


@app.callback()
def main_options(
    db: Optional[str] = typer.Option(
        None, "--db", help="Experiment store as an SQLAlchemy URL (env TARP_DB; default sqlite:///runs.db)."
    ),
    verbose: bool = typer.Option(False, "--verbose", "-v", help="Show tracebacks for errors."),
):
    state.db_url = db or db_url_from_env()
    state.verbose = verbose
    keep_freed_memory()  # before any command allocates its tensors (tarp_core/memory.py)


def _register():
    """Each command group lives in its own module; importing it adds its commands to `app`."""
    import importlib

    for name in ("expert_cmd", "collect_cmd", "datasets_cmd", "pretrain_cmd", "transfer_cmd",
                 "runs_cmd", "report_cmd", "demo_cmd", "probe_cmd", "saliency_cmd", "experiment_cmd",
                 "encoders_cmd"):
        try:
            module = importlib.import_module(f"tarp_cli.{name}")
        except ModuleNotFoundError as err:
            if err.name == f"tarp_cli.{name}":
                continue  # a command group not built yet
            raise
        module.register(app)
    from tarp_cli.help_format import tidy_help

    tidy_help(app)


_register()
