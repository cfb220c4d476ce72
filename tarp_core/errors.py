"""Exceptions the CLI maps to exit codes.

`BadInput` is the user's mistake (unknown name, missing file, mismatched
encoder): the CLI prints its one-line message and exits with code 2. Any other
exception is a failure (exit code 1).
"""


class TarpError(Exception):
    """Base class of tarp's own errors."""


class BadInput(TarpError):
    """The user gave a value tarp cannot accept. The message names the bad value and the accepted ones."""


def unknown(kind: str, value: object, accepted) -> BadInput:
    """The standard error for a name that is not one of the accepted names."""
    accepted = ", ".join(str(a) for a in accepted)
    return BadInput(f"unknown {kind} {value!r}; accepted: {accepted}")
