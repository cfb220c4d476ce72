"""Distractor backgrounds (placeholder kept minimal until the full sources land)."""

import numpy as np

KEY_COLOUR = (255, 0, 255)


class _NoDistractor:
    def reset(self, rng) -> int:
        return -1

    def frame(self, t):
        return None


def make_distractor(spec, image_size, split="train"):
    return _NoDistractor()


def composite(frame, background):
    if background is None:
        return frame
    mask = (frame == np.array(KEY_COLOUR, np.uint8)).all(-1)
    frame[mask] = background[mask]
    return frame
