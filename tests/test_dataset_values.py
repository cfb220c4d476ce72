"""Malformed datasets are refused by `tarp datasets verify` and by the loader (issue 35, item 7): an episode
that declares frames it never stored, NaN or infinite values, frames that would not fit in memory."""

import h5py
import numpy as np
import pytest

from tarp_core.data.hdf5 import open_dataset
from tarp_core.data.offline import OfflineData
from tarp_core.errors import BadInput

from helpers import run_tarp, write_squares


def declare_frames(path, frames: int):
    """Rewrite episode 0 of `path` to declare `frames` frames (and the rows that go with them) while storing
    two: chunked datasets whose other chunks were never written, as a crafted file has them."""
    with h5py.File(path, "r+") as f:
        group = f["episode_00000"]
        old = group["observations"][:2]
        h, w, c = old.shape[1:]
        for key in list(group.keys()):
            if key != "infos":
                del group[key]
        del group["infos"]
        obs = group.create_dataset("observations", shape=(frames, h, w, c), dtype=np.uint8, chunks=(1, h, w, c),
                                   compression="lzf")
        obs[:2] = old
        steps = frames - 1
        group.create_dataset("actions", shape=(steps, 2), dtype=np.float32, chunks=(4096, 2))
        group.create_dataset("rewards", shape=(steps,), dtype=np.float32, chunks=(4096,))
        group.create_dataset("terminations", shape=(steps,), dtype=bool, chunks=(4096,))
        group.create_dataset("truncations", shape=(steps,), dtype=bool, chunks=(4096,))
        group.create_dataset("infos/state", shape=(frames, 4), dtype=np.float32, chunks=(4096, 4))
        group.create_dataset("infos/background_id", shape=(frames,), dtype=np.int32, chunks=(4096,))
        others = sum(f[k]["actions"].shape[0] for k in f if k != "episode_00000")
        f.attrs["total_steps"] = others + steps


def test_an_episode_declaring_frames_it_never_stored_is_refused(tmp_path):
    path = write_squares(tmp_path / "walk.h5", "walk", episodes=2, steps=6)
    declare_frames(path, 1_000_001)
    assert (tmp_path / "walk.h5").stat().st_size < 1_000_000
    with pytest.raises(BadInput, match="declares 1000001 frames but stores 2"):
        open_dataset(path)
    verified = run_tarp(tmp_path, "datasets", "verify", str(path), timeout=120)
    assert verified.returncode == 2 and "INVALID" in verified.stdout and "declares 1000001 frames" in verified.stdout


@pytest.mark.parametrize("key, value", [("rewards", np.nan), ("actions", np.inf), ("infos/state", -np.inf)])
def test_nan_or_infinite_values_are_refused_before_training(tmp_path, key, value):
    path = write_squares(tmp_path / "walk.h5", "walk", episodes=2, steps=6)
    with h5py.File(path, "r+") as f:
        data = f[f"episode_00001/{key}"]
        row = data[()]
        row.flat[3] = value
        data[...] = row
    with pytest.raises(BadInput, match=f"episode_00001/{key} holds NaN or infinite values"):
        OfflineData.load([path])
    verified = run_tarp(tmp_path, "datasets", "verify", str(path), timeout=120)
    assert verified.returncode == 2 and "holds NaN or infinite values" in verified.stdout


def test_frames_that_would_not_fit_in_memory_are_refused_before_allocating(tmp_path, monkeypatch):
    import builtins
    import io

    path = write_squares(tmp_path / "walk.h5", "walk", episodes=2, steps=6)
    real_open = builtins.open

    def small_machine(name, *args, **kwargs):  # 64 KiB of memory available
        if str(name) == "/proc/meminfo":
            return io.StringIO("MemTotal: 64 kB\nMemAvailable: 64 kB\n")
        return real_open(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "open", small_machine)
    with pytest.raises(BadInput, match="GiB of memory available"):
        OfflineData.load([path])
