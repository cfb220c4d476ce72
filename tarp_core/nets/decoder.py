"""The image decoder of the reconstruction and prediction objectives (vae, pred-o, pred-r+o).

It mirrors the shared encoder (nets/encoder.py): a linear map from the input vector to
the encoder's last conv map (64 x 4 x 4), then transposed convs with kernel 3, stride 2
and the encoder's channels in reverse (64 -> 32 -> 16 -> 8 -> out for 64x64 images),
LeakyReLU between layers. The output is linear, in the [-1, 1] pixel scale of the
encoder's input (see `to_unit_range`), so it is trained with a squared error. Like the encoder it
runs channels-last: its transposed convolutions take about half the time there on the CPU (oneDNN;
docs/results.md, "The heavy paths"), and its output comes back in that layout.
"""

import torch
from torch import nn

from tarp_core.nets.encoder import FINAL_MAP, conv_channels


class ConvDecoder(nn.Module):
    """A vector `(B, in_dim)` -> images `(B, out_channels, image_size, image_size)` in [-1, 1] scale."""

    def __init__(self, in_dim: int, out_channels: int, image_size: int = 64):
        super().__init__()
        channels = conv_channels(image_size)             # encoder order, e.g. (8, 16, 32, 64)
        self.top = channels[-1]
        self.linear = nn.Linear(in_dim, self.top * FINAL_MAP * FINAL_MAP)
        widths = list(reversed(channels)) + [out_channels]  # e.g. 64, 32, 16, 8, out
        layers = []
        for i, (a, b) in enumerate(zip(widths[:-1], widths[1:])):
            layers.append(nn.ConvTranspose2d(a, b, kernel_size=3, stride=2, padding=1, output_padding=1))
            if i < len(widths) - 2:
                layers.append(nn.LeakyReLU())
        self.deconvs = nn.Sequential(*layers).to(memory_format=torch.channels_last)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = nn.functional.leaky_relu(self.linear(x)).view(-1, self.top, FINAL_MAP, FINAL_MAP)
        return self.deconvs(h.contiguous(memory_format=torch.channels_last))
