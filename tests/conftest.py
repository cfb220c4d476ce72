"""Fixtures shared by the objective tests."""

import os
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


@pytest.fixture(autouse=True)
def _no_store_password_outlives_its_test():
    """A recipe run in-process sets PGPASSWORD for the workers it starts (recipes.runner.worker_store_url):
    put the environment back, so that no later test (a Ray cluster's nodes) connects through a leaked one."""
    before = os.environ.get("PGPASSWORD")
    yield
    if before is None:
        os.environ.pop("PGPASSWORD", None)
    else:
        os.environ["PGPASSWORD"] = before


def pytest_collection_modifyitems(items):
    """The slow end-to-end tests (`-m slow`) run for many minutes: they get 30 minutes before
    pyproject's per-test timeout (600 s, for a test that hangs) stops them."""
    for item in items:
        if item.get_closest_marker("slow") and not item.get_closest_marker("timeout"):
            item.add_marker(pytest.mark.timeout(1800))
