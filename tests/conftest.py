"""Fixtures shared by the objective tests."""

import sys
from pathlib import Path

import pytest

# Let test modules `from helpers import ...` under any pytest import mode and working directory.
HERE = str(Path(__file__).resolve().parent)
if HERE not in sys.path:
    sys.path.insert(0, HERE)

from helpers import SMALL, write_squares  # noqa: E402
from tarp_core.data.offline import OfflineData  # noqa: E402


@pytest.fixture(scope="module")
def squares(tmp_path_factory):
    """Two tiny square datasets (walk, walk_back), loaded without returns."""
    folder = tmp_path_factory.mktemp("squares")
    files = [write_squares(folder / f"{task}-expert.h5", task, episodes=6, steps=30, seed=i, size=SMALL)
             for i, task in enumerate(("walk", "walk_back"))]
    return OfflineData.load(files)
