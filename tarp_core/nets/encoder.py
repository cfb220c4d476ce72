"""The shared image encoder of every method (paper appendix D).

Conv layers with 8-16-32-64 channels, kernel 3, stride 2, LeakyReLU, then a linear
map to the latent. 64x64 inputs take four conv layers (64 -> 4x4 maps); every
doubling of the image size adds one more 64-channel layer, so 128x128 takes five.
Inputs are pixel values 0..255, normally uint8 tensors `(B, frame_stack*C, H, W)`;
they are scaled to [-1, 1] here, so batches stay uint8 until they reach the network.
"""

import math
from typing import Dict

import torch
from torch import nn

ARCHITECTURE = "conv4-8.16.32.64-k3s2-leakyrelu"
BASE_CHANNELS = (8, 16, 32, 64)
FINAL_MAP = 4  # spatial size of the last conv map


def conv_channels(image_size: int):
    """Channels of each conv layer for a square image of `image_size` pixels."""
    if image_size < 32 or image_size & (image_size - 1):
        raise ValueError(f"image size must be a power of two >= 32, got {image_size}")
    layers = int(math.log2(image_size // FINAL_MAP))
    return BASE_CHANNELS[:layers] + (BASE_CHANNELS[-1],) * max(0, layers - len(BASE_CHANNELS))


class ConvEncoder(nn.Module):
    """uint8 frames `(B, in_channels, image_size, image_size)` -> latent `(B, latent)`."""

    def __init__(self, image_size: int = 64, in_channels: int = 9, latent: int = 256, frame_stack: int = 3):
        super().__init__()
        if in_channels % frame_stack:
            raise ValueError(f"in_channels {in_channels} is not a multiple of frame_stack {frame_stack}")
        self.image_size = image_size
        self.in_channels = in_channels
        self.frame_stack = frame_stack
        self.latent = latent
        layers, width = [], in_channels
        for channels in conv_channels(image_size):
            layers += [nn.Conv2d(width, channels, kernel_size=3, stride=2, padding=1), nn.LeakyReLU()]
            width = channels
        self.convs = nn.Sequential(*layers).to(memory_format=torch.channels_last)
        final = image_size // 2 ** len(conv_channels(image_size))
        self.linear = nn.Linear(width * final * final, latent)

    @property
    def spec(self) -> Dict:
        """What the encoder expects and gives; checked against the env when it is loaded."""
        return {
            "architecture": ARCHITECTURE,
            "image_size": self.image_size,
            "channels": self.in_channels // self.frame_stack,
            "frame_stack": self.frame_stack,
            "latent": self.latent,
        }

    @classmethod
    def from_spec(cls, spec: Dict) -> "ConvEncoder":
        if spec.get("architecture") != ARCHITECTURE:
            raise ValueError(f"unknown encoder architecture {spec.get('architecture')!r}; this build has {ARCHITECTURE}")
        return cls(image_size=spec["image_size"], in_channels=spec["channels"] * spec["frame_stack"],
                   latent=spec["latent"], frame_stack=spec["frame_stack"])

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Pixels 0..255 (uint8, or float in that scale) -> latent."""
        return self.encode_unit(to_unit_range(obs) if obs.dtype == torch.uint8 else obs / 127.5 - 1.0)

    def encode_unit(self, x: torch.Tensor) -> torch.Tensor:
        """Frames already in [-1, 1] (`to_unit_range`) -> latent: for objectives that also need those
        frames as float (a reconstruction target), so that a batch is converted once."""
        return self.linear(self.convs(x.contiguous(memory_format=torch.channels_last)).flatten(1))

    def encode_unit_with_maps(self, x: torch.Tensor):
        """As `encode_unit`, also returning each conv layer's output map (first layer first): the skips a
        decoder built with `skips=True` takes (the prediction objectives' U-Net-style decoder)."""
        h, maps = x.contiguous(memory_format=torch.channels_last), []
        for layer in self.convs:
            h = layer(h)
            if isinstance(layer, nn.LeakyReLU):
                maps.append(h)
        return self.linear(h.flatten(1)), maps


def to_unit_range(frames: torch.Tensor) -> torch.Tensor:
    """uint8 pixels 0..255 -> float32 in [-1, 1], the scale the encoder sees and decoders output.

    Image batches `(B, C, H, W)` come back channels-last, the layout the convolutions run fastest in
    on the CPU (oneDNN, about 2x): the layout changes on the uint8 batch, a quarter of the bytes,
    then one float copy is scaled in place (measured the fastest way: docs/results.md, "The heavy
    paths")."""
    if frames.dim() == 4:
        frames = frames.contiguous(memory_format=torch.channels_last)
    return frames.float().mul_(1 / 127.5).sub_(1.0)  # in place on the fresh float copy
