"""How options read in `--help`, set once for every command: a flag shows no `<bool>` beside it, and an option
whose help text already says its default does not repeat it as `[default: ...]`."""

import inspect
import re

import typer
from typer.core import TyperOption
from typer.models import OptionInfo

_SAYS_DEFAULT = re.compile(r"\bdefault\b", re.IGNORECASE)
_display_type = TyperOption.display_type_rich


def _no_type_for_flags(self, ctx):
    """A flag (--json, --help, ...) takes no value: typer would show `<bool>` in the type column."""
    return None if self.is_flag and self.metavar is None else _display_type(self, ctx)


TyperOption.display_type_rich = _no_type_for_flags  # every option typer builds, the help option included


def tidy_help(app: typer.Typer) -> None:
    """Options of every command of `app` and its sub-apps whose help says their default show it only there
    (before the first call builds them)."""
    callbacks = [c.callback for c in app.registered_commands]
    if app.registered_callback is not None:
        callbacks.append(app.registered_callback.callback)
    for group in app.registered_groups:
        tidy_help(group.typer_instance)
    for callback in filter(None, callbacks):
        for parameter in inspect.signature(callback).parameters.values():
            info = parameter.default
            if not isinstance(info, OptionInfo):
                continue
            if info.help and _SAYS_DEFAULT.search(info.help):
                info.show_default = False
