"""File names made from names that come from a file or a user, and output paths kept inside their folder
(DESIGN.md, "Security rules").

    safe_name("../../etc/x")        -> "..-..-etc-x"   (no separator, never "", "." or "..", no leading dot)
    inside(folder, folder / name)   -> the path, or BadInput when it resolves outside `folder`

A policy label, task, suite, method or dataset id read from a dataset's attributes, a Minari metadata.json
or a checkpoint becomes part of a file name only through `safe_name`; a path built from one is checked
with `inside` before anything is written there.
"""

import re
from pathlib import Path

from tarp_core.errors import BadInput

DATASETS = "datasets"  # the workspace folder of collected datasets: <workspace>/datasets/<suite>/<task>-<policy>.h5


def recipe_datasets(setting: str) -> Path:
    """`datasets/recipes/<setting>`: a recipe's collections of one setting (scale, episodes, ...), relative to
    its workspace; part of each collection's key, so it must not change."""
    return Path(DATASETS) / "recipes" / setting

_UNSAFE = re.compile(r"[^A-Za-z0-9._:+@=,-]")  # separators, spaces, control and shell characters


def safe_name(text) -> str:
    """`text` as one file-name part: every unsafe character becomes '-', leading dots go (no hidden file,
    no '.' or '..'), and an empty result is '_'. Names tarp makes itself (walk_back, noisy0.3) pass
    unchanged."""
    name = _UNSAFE.sub("-", str(text)).lstrip(".")
    return name or "_"


def inside(folder, path) -> Path:
    """`path`, refused in one line when it does not resolve to a place inside `folder` (links followed)."""
    root, where = Path(folder).resolve(), Path(path).resolve()
    if where != root and root not in where.parents:
        raise BadInput(f"refusing to write {path}: it lies outside {folder}")
    return Path(path)
