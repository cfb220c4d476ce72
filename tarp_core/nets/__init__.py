"""Networks shared by the objectives and downstream learners."""

from tarp_core.nets.encoder import ARCHITECTURE, ConvEncoder, conv_channels
from tarp_core.nets.mlp import mlp

__all__ = ["ARCHITECTURE", "ConvEncoder", "conv_channels", "mlp"]
