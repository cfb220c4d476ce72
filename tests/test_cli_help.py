"""`--help` reads as a good CLI's does (issue 37): a flag shows no `<bool>`, and each option says its default once."""

import re

import typer
from typer.testing import CliRunner

from tarp_cli.main import app


def commands(command, path=()):
    """(path, click command) of every command of the app, groups included."""
    yield path, command
    for name, sub in getattr(command, "commands", {}).items():
        yield from commands(sub, path + (name,))


def test_no_help_shows_bool_or_a_default_twice():
    root = typer.main.get_command(app)
    runner = CliRunner()
    checked = 0
    for path, command in commands(root):
        shown = runner.invoke(app, [*path, "--help"], env={"COLUMNS": "200"}, terminal_width=200)
        assert shown.exit_code == 0, (path, shown.output)
        assert "<bool>" not in shown.output, path
        rows = re.split(r"\n│ (?=--|-\w)", shown.output)
        for row in rows[1:]:
            said = len(re.findall(r"\bdefault\b", row, re.IGNORECASE))
            assert said <= 1, (path, row)
        checked += 1
    assert checked > 20  # every command and group: tarp transfer, tarp runs list, tarp encoders export, ...


def test_a_default_the_help_text_leaves_out_is_still_shown():
    shown = CliRunner().invoke(app, ["transfer", "--help"], env={"COLUMNS": "200"}, terminal_width=200)
    assert re.search(r"--size .*\[default: small\]", shown.output)  # said nowhere else
    assert "[default: 1]" not in shown.output  # --threads: "The default (1) leaves ..." says it
