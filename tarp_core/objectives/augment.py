"""Batch augmentation on uint8 frames (kept uint8: the encoder converts to float).

The one random shift of tarp: pretraining objectives (tarp_core.objectives.trainer) and the RL learners
that train an encoder (scratch, finetune, policy-transfer: tarp_core.rl.offpolicy's SAC, tarp_core.rl.ppo) use it.
"""

import torch

RL_SHIFT_PAD = 4  # "sac.augment" / "ppo.augment" = "shift": DrQ's 4 px (the paper's code crops 64 of 70 px, +-3)


def random_shift(frames: torch.Tensor, pad: int, generator: torch.Generator, probability: float = 1.0) -> torch.Tensor:
    """DrQ's random shift: pad by `pad` pixels (edge replicate) and crop back at a random offset.

    Each sample is shifted with `probability`; all frames of one stack get the same shift. `frames` is
    (B, C, H, W), any dtype. See `shift_frames`.
    """
    if pad <= 0 or probability <= 0:
        return frames
    b = frames.shape[0]
    shifts = torch.randint(-pad, pad + 1, (b, 2), generator=generator)  # drawn on the host generator
    if probability < 1:
        shifts[torch.rand(b, generator=generator) >= probability] = 0
    return shift_frames(frames, shifts)


def shift_frames(frames: torch.Tensor, shifts: torch.Tensor) -> torch.Tensor:
    """Frames (B, C, H, W) each moved by its (row, column) offset in `shifts` (B, 2), edges replicated.

    Done as one gather of clamped pixel coordinates, which equals replicate padding plus a crop without
    building the padded batch (5x faster than gathering rows and then columns). A channels-last batch
    (the layout replay stacks and encoders use) is gathered in that layout and comes back in it, so the
    shift costs no layout change.
    """
    b, c, h, w = frames.shape
    shifts = shifts.to(frames.device)
    rows = (torch.arange(h, device=frames.device) + shifts[:, :1]).clamp_(0, h - 1)
    cols = (torch.arange(w, device=frames.device) + shifts[:, 1:]).clamp_(0, w - 1)
    flat = rows[:, :, None] * w + cols[:, None, :]
    if c > 1 and frames.is_contiguous(memory_format=torch.channels_last):
        pixels = frames.permute(0, 2, 3, 1).reshape(b, h * w, c)  # a view: the batch's own layout
        moved = pixels.gather(1, flat.view(b, h * w, 1).expand(b, h * w, c))
        return moved.view(b, h, w, c).permute(0, 3, 1, 2)
    flat = flat.view(b, 1, h * w)
    return frames.reshape(b, c, h * w).gather(2, flat.expand(b, c, h * w)).view(b, c, h, w)
