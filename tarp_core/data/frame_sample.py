"""A fixed, seeded sample of frame stacks from dataset files, read without loading the files whole.

    stacks = sample_stacks(files, frame_stack=3, count=10_000, seed=0)   # (N, frame_stack*C, H, W) uint8

Each stack ends at a frame drawn uniformly (without replacement) from every frame of every episode of
the files, and is built as the env and OfflineData build theirs: oldest frame first, the episode's first
frame repeated before its start. Nothing is held but the sample: each episode is read once, from the
first to the last frame its stacks need (about 4 s for 10,000 stacks of 90 episodes of 501 frames, one
core). The same files, count and seed give the same stacks, in the same order (file, episode, frame).
"""

from typing import Sequence

import numpy as np

from tarp_core.errors import BadInput


def sample_stacks(files: Sequence[str], frame_stack: int, count: int, seed: int) -> np.ndarray:
    from tarp_core.data.hdf5 import open_dataset

    if count < 1 or frame_stack < 1:
        raise ValueError(f"count and frame_stack must be positive, got {count}, {frame_stack}")
    opened = [open_dataset(path) for path in files]
    try:
        lengths = [(f, e, steps + 1) for f, ds in enumerate(opened) for e, steps in enumerate(ds.episode_lengths)]
        if not lengths:
            raise BadInput(f"the datasets hold no episodes: {', '.join(map(str, files))}")
        shapes = {tuple(ds.image_shape) for ds in opened}
        if len(shapes) > 1:
            raise BadInput(f"the datasets hold frames of different shapes ({sorted(shapes)}); sample one kind")
        sizes = np.array([n for _, _, n in lengths], np.int64)
        total = int(sizes.sum())
        chosen = np.sort(np.random.default_rng(int(seed)).choice(total, size=min(int(count), total), replace=False))
        starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        episode_of = np.searchsorted(starts, chosen, side="right") - 1
        h, w, c = shapes.pop()
        out = np.empty((len(chosen), frame_stack * c, h, w), np.uint8)
        offsets = np.arange(-(frame_stack - 1), 1)
        row = 0
        for e in np.unique(episode_of):
            ends = chosen[episode_of == e] - starts[e]                  # frame index within the episode
            wanted = np.maximum(ends[:, None] + offsets, 0)             # (n, frame_stack)
            rows, where = np.unique(wanted, return_inverse=True)
            f, episode, _ = lengths[e]
            frames = opened[f].frames(episode, rows)                   # (len(rows), H, W, C)
            stacks = frames[where.reshape(wanted.shape)]               # (n, frame_stack, H, W, C)
            out[row:row + len(ends)] = stacks.transpose(0, 1, 4, 2, 3).reshape(len(ends), frame_stack * c, h, w)
            row += len(ends)
        return out
    finally:
        for ds in opened:
            ds.close()
