"""Which code made a run: tarp's version and the git commit it runs from (recorded on every run)."""

import re
from functools import lru_cache
from pathlib import Path


@lru_cache(maxsize=1)
def code_version() -> str:
    """tarp's version plus the git commit it runs from, when it runs from a git checkout."""
    import subprocess

    import tarp_core

    version = tarp_core.__version__
    root = Path(tarp_core.__file__).resolve().parents[1]
    if not (root / ".git").exists():
        return version
    try:
        sha = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], check=True,
                             capture_output=True, text=True, timeout=5).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "diff", "--quiet", "HEAD", "--"],
                               capture_output=True, timeout=5).returncode == 1
    except (OSError, subprocess.SubprocessError):
        return version
    if not re.fullmatch(r"[0-9a-f]{4,40}", sha):
        return version
    return f"{version}+g{sha}{'.dirty' if dirty else ''}"
