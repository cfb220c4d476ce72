"""A tarp encoder as a TorchScript file that keeps the external-encoder contract (tarp_core.external_encoders).

    path = export_torchscript("3", "tarp-bc.pt", store)   # a pretrain run id or an encoder checkpoint file

The file maps float32 stacks in [0, 1] to the encoder's features, the same features to the last bit
as the run's own encoder gives for the same frames (checked after writing): a transfer, probe or saliency
map from the file equals the one from the run. Anyone with torch can load it (torch.jit.load), with no
tarp installed.
"""

import copy
import warnings
from pathlib import Path

import torch
from torch import nn

from tarp_core.errors import TarpError


class ScriptableEncoder(nn.Module):
    """tarp's conv encoder behind the contract: [0, 1] floats in, its features out."""

    image_size: int
    channels: int
    frame_stack: int
    channels_last: bool  # take the batch channels-last (tarp_core.external_encoders): no float layout change
    provenance: str

    def __init__(self, encoder, provenance: str):
        super().__init__()
        self.image_size = int(encoder.image_size)
        self.frame_stack = int(encoder.frame_stack)
        self.channels = int(encoder.in_channels) // self.frame_stack
        self.channels_last = True
        self.provenance = provenance
        self.convs = copy.deepcopy(encoder.convs)
        self.linear = copy.deepcopy(encoder.linear)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # x * 255 rounds back to the exact pixel value, then the encoder's own scaling (to_unit_range) and
        # layout: the features are the run's, bit for bit.
        pixels = (x * 255.0).round_().contiguous(memory_format=torch.channels_last)
        return self.linear(self.convs(pixels.mul_(1.0 / 127.5).sub_(1.0)).flatten(1))


def export_torchscript(source, path, store=None) -> Path:
    """Write the encoder of `source` (a pretrain run id or encoder checkpoint) to `path` as TorchScript;
    returns the path. Fails (TarpError) if the written file's features differ from the encoder's."""
    from tarp_core.encoders import atomic_save, load_checkpoint, load_encoder
    from tarp_core.external_encoders import load_external

    ckpt, who = load_checkpoint(source, store)
    encoder, ckpt = load_encoder(source, store=store, expect=ckpt["spec"])
    provenance = f"{ckpt.get('method') or 'pretrained'} encoder of {who}"
    with warnings.catch_warnings():  # torch 2.13 marks TorchScript deprecated; it is the contract's format
        warnings.simplefilter("ignore", DeprecationWarning)
        scripted = torch.jit.script(ScriptableEncoder(encoder.eval(), provenance))
        path = atomic_save(scripted, Path(path), save=torch.jit.save)
    _check_same_features(encoder, load_external(path), path)
    return path


def _check_same_features(encoder, exported, path: Path) -> None:
    frames = torch.randint(0, 256, (4, encoder.in_channels, encoder.image_size, encoder.image_size),
                           generator=torch.Generator().manual_seed(0), dtype=torch.uint8)
    with torch.no_grad():
        if not torch.equal(encoder(frames), exported(frames)):
            Path(path).unlink(missing_ok=True)
            raise TarpError(f"the TorchScript encoder written to {path} gives other features than the encoder; "
                            "nothing was kept")
