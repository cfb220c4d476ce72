"""The image decoder of the reconstruction and prediction objectives (vae, pred-o, pred-r+o).

It mirrors the shared encoder (nets/encoder.py): a linear map from the input vector to
the encoder's last conv map (64 x 4 x 4), then transposed convs with kernel 3, stride 2
and the encoder's channels in reverse (64 -> 32 -> 16 -> 8 -> out for 64x64 images),
LeakyReLU between layers. The output is linear, in the [-1, 1] pixel scale of the
encoder's input (see `to_unit_range`), so it is trained with a squared error. Like the encoder it
runs channels-last: its transposed convolutions take about half the time there on the CPU (oneDNN;
docs/results.md, "The heavy paths"), and its output comes back in that layout.

With `skips=True` each transposed conv also takes the encoder's conv map of its input's resolution,
concatenated to its input (a U-Net; the skips of SVG's and the paper code's video predictors, from a
context frame: `ConvEncoder.encode_unit_with_maps`).
"""

import torch
import torch.nn.functional as F
from torch import nn

from tarp_core.nets.encoder import FINAL_MAP, conv_channels


class ConvDecoder(nn.Module):
    """A vector `(B, in_dim)` -> images `(B, out_channels, image_size, image_size)` in [-1, 1] scale."""

    def __init__(self, in_dim: int, out_channels: int, image_size: int = 64, skips: bool = False):
        super().__init__()
        channels = conv_channels(image_size)             # encoder order, e.g. (8, 16, 32, 64)
        self.top = channels[-1]
        self.skips = skips
        self.linear = nn.Linear(in_dim, self.top * FINAL_MAP * FINAL_MAP)
        widths = list(reversed(channels)) + [out_channels]  # e.g. 64, 32, 16, 8, out
        layers = []
        for i, (a, b) in enumerate(zip(widths[:-1], widths[1:])):
            # a skip map at this resolution has as many channels as the input (the encoder's layer)
            layers.append(nn.ConvTranspose2d(2 * a if skips else a, b, kernel_size=3, stride=2, padding=1,
                                             output_padding=1))
            if i < len(widths) - 2:
                layers.append(nn.LeakyReLU())
        self.deconvs = nn.Sequential(*layers).to(memory_format=torch.channels_last)

    def forward(self, x: torch.Tensor, skips=None) -> torch.Tensor:
        """`skips`: with `skips=True`, the encoder's conv maps (`encode_unit_with_maps`, first layer first),
        each `(B, ...)` for the B vectors of `x`."""
        h = nn.functional.leaky_relu(self.linear(x)).view(-1, self.top, FINAL_MAP, FINAL_MAP)
        h = h.contiguous(memory_format=torch.channels_last)
        if not self.skips:
            return self.deconvs(h)
        maps = iter(reversed(skips))                     # the last conv map (FINAL_MAP) first
        for layer in self.deconvs:
            if isinstance(layer, nn.ConvTranspose2d):
                h = torch.cat([h, next(maps)], 1)
            h = layer(h)
        return h


def pixel_mse(recon: torch.Tensor, target: torch.Tensor, reduction: str = "mean") -> torch.Tensor:
    """Squared error of decoded frames (`(..., C, H, W)`, channels-last as the decoder outputs them)
    against their targets: `F.mse_loss` on the channels-last views `(..., H, W, C)`. On the 4-d
    tensors themselves the kernel's gradient comes back NCHW and the transposed convolutions'
    backward copies it to channels-last again (a vae step's last layer and loss: 92-103 ms against
    70-72 ms; docs/results.md, "The heavy paths"). With `reduction="none"` the result is laid out
    `(..., H, W, C)`: reduce it over its last three axes."""
    return F.mse_loss(recon.movedim(-3, -1), target.movedim(-3, -1), reduction=reduction)
