"""What a transfer's agent sees, the one type both transfer loops (tarp_core.rl.offpolicy's SAC and SQIL,
tarp_core.rl.onpolicy's PPO) take: the run layer resolves a transfer's source name into it
(tarp_core.runs.transfer.representation)."""

from dataclasses import dataclass, field
from typing import Dict, Optional

import numpy as np
import torch


@dataclass
class Representation:
    """What the agent sees: `kind` is oracle | frozen | trained (finetune or scratch)."""

    kind: str
    label: str                     # the method name reports group by
    encoder: Optional[torch.nn.Module] = None
    parent_run: Optional[int] = None
    checkpoint: Optional[Dict] = None
    actor: Optional[Dict] = None   # policy-transfer: the pretrained SAC actor's weights
    scratch: bool = False          # the encoder is drawn at random per seed
    env_options: Dict = field(default_factory=dict)  # make's image_size, frame_stack, action_repeat for it
    state_scale: Optional[np.ndarray] = None  # the oracle reads info["state"] / state_scale (None: as it is)

    def state(self, state) -> np.ndarray:
        """The oracle's input from the env's true state (info["state"], or rows of them), scaled when the
        transfer's config says so."""
        state = np.asarray(state, np.float32)
        return state if self.state_scale is None else state / self.state_scale
