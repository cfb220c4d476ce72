"""A full disk is one line, exit 1, the run marked failed and what was written kept (issue 35, item 4): on a
real, small tmpfs (root only, as CI runs; skipped elsewhere)."""

import os
import subprocess

import h5py
import pytest
import torch

from tarp_core.data.hdf5 import open_dataset
from tarp_core.diskspace import DiskFull
from tarp_core.encoders import atomic_save
from tarp_core.store import Store

from helpers import run_tarp


@pytest.fixture
def small_disk(tmp_path):
    """A tmpfs of 6 MiB at tmp_path/disk, unmounted after the test; `resize(mib)` grows it."""
    where = tmp_path / "disk"
    where.mkdir()
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=6m", "tmpfs", str(where)], capture_output=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {mounted.stderr.decode().strip()}")

    def resize(mib: int) -> None:
        subprocess.run(["mount", "-o", f"remount,size={mib}m", str(where)], check=True)

    try:
        yield where, resize
    finally:
        subprocess.run(["umount", "-l", str(where)], capture_output=True)


def test_collect_on_a_full_disk_fails_cleanly_and_resumes_once_there_is_room(tmp_path, small_disk):
    disk, resize = small_disk
    args = ["collect", "--tasks", "stand", "--episodes", "6", "--max-steps", "100", "--out", str(disk / "data")]
    full = run_tarp(tmp_path, *args, timeout=600)
    assert full.returncode == 1, full.stderr
    [line] = [l for l in full.stderr.strip().splitlines() if l.startswith("failed")]
    assert line.startswith("failed: no space left on the device of") and "--resume" in line
    assert "Traceback" not in full.stderr
    [run] = Store(f"sqlite:///{tmp_path}/runs.db").list_runs(kind="collect")
    assert run.status == "failed" and "no space left" in run.error
    [partial] = list((disk / "data").glob("**/*.partial"))
    with h5py.File(partial, "r") as kept:  # the finished episodes, whole
        assert 1 <= int(kept.attrs["total_episodes"]) < 6
    resize(64)
    done = run_tarp(tmp_path, *args, "--resume", timeout=600)
    assert done.returncode == 0, done.stderr
    [path] = list((disk / "data").glob("**/*.h5"))
    with open_dataset(path) as ds:
        assert ds.num_episodes == 6


def test_a_checkpoint_that_does_not_fit_leaves_the_last_one_whole_and_no_tmp(small_disk):
    disk, _ = small_disk
    atomic_save({"weights": torch.zeros(1000)}, disk / "resume.pt")
    with pytest.raises(DiskFull, match="no space left on the device"):
        atomic_save({"weights": torch.zeros(3 * 2 ** 20)}, disk / "resume.pt")  # 12 MiB on a 6 MiB disk
    assert sorted(p.name for p in disk.iterdir()) == ["resume.pt"]
    assert torch.load(disk / "resume.pt", weights_only=True)["weights"].shape == (1000,)
