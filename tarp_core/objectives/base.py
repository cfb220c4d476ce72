"""The interface every pretraining objective implements (see DESIGN.md "Objective").

An objective is an `nn.Module` holding the shared `encoder` and its own heads. It
declares what its batches must hold (`requires`, checked against the data before a
run starts), what to ask the sampler for (`sample_kwargs`), which batch entries are
images to augment (`image_keys`), and computes `loss(batch) -> (loss, metrics)`.
The shared trainer (trainer.py) does everything else.

Its hyperparameters are declared on the class, the one place their defaults live:
`defaults` (the method's own keys, layered over config.PRETRAIN_COMMON) and `suite_defaults`
(suite name -> the values that differ on that suite). `objectives.pretrain_config` resolves them
for a run; `self.config` is the given config over the same defaults, so an objective reads
`self.config[key]` and never repeats a default.
"""

from typing import ClassVar, Dict, FrozenSet, Mapping, Optional, Tuple

import torch
from torch import nn

from tarp_core.config import PRETRAIN_COMMON
from tarp_core.data.offline import DataInfo
from tarp_core.nets.encoder import ConvEncoder


class Objective(nn.Module):
    name: str = ""
    requires: FrozenSet[str] = frozenset()   # of "actions", "rewards"
    image_keys: Tuple[str, ...] = ("obs",)    # batch entries the trainer augments
    headline: str = ""                        # metric shown beside the loss on the progress bar
    defaults: ClassVar[Dict] = {}             # the method's hyperparameters and their default values
    suite_defaults: ClassVar[Dict[str, Dict]] = {}  # suite -> values that differ there from `defaults`

    def __init__(self, config: Dict, info: DataInfo, encoder: Optional[ConvEncoder] = None):
        super().__init__()
        self.config = self.with_defaults(config)
        self.info = info
        self.latent = int(self.config["latent"])
        self.encoder = encoder if encoder is not None else ConvEncoder(
            image_size=info.image_size, in_channels=info.channels * info.frame_stack,
            latent=self.latent, frame_stack=info.frame_stack)

    @classmethod
    def hyperparameters(cls, suite: Optional[str] = None) -> Dict:
        """The method's own keys and their defaults on `suite` (without the common ones)."""
        return {**cls.defaults, **cls.suite_defaults.get(suite, {})}

    @classmethod
    def with_defaults(cls, config: Mapping) -> Dict:
        """`config` over the common and the method's default values (a partial config is completed)."""
        return {**PRETRAIN_COMMON, **cls.defaults, **config}

    @classmethod
    def unmet(cls, info: DataInfo) -> Optional[str]:
        """Why this objective cannot train on data described by `info`, or None if it can."""
        if "rewards" in cls.requires and not info.has_rewards:
            files = [f for f, r in zip(info.files, info.file_has_rewards) if not r]
            verb = "holds" if len(files) == 1 else "hold"
            return f"{cls.name} needs rewards but {', '.join(files)} {verb} demonstrations only"
        return None

    @classmethod
    def data_gamma(cls, config: Dict) -> Optional[float]:
        """The discount with which the data's returns are computed at load time (None: no returns)."""
        return None

    @property
    def sample_kwargs(self) -> Dict:
        """Keyword arguments for `OfflineData.sample` (horizon, positive_offset, next_obs)."""
        return {}

    @property
    def augmentation(self) -> Tuple[int, float]:
        """(random-shift padding in pixels, probability a sample is shifted)."""
        return int(self.config["augment.shift"]), 1.0

    def loss(self, batch: Dict[str, torch.Tensor]) -> Tuple[torch.Tensor, Dict[str, float]]:
        raise NotImplementedError

    def checkpoint_extras(self) -> Dict:
        """Entries the encoder checkpoint carries besides the encoder (e.g. a pretrained policy head)."""
        return {}

    def after_step(self) -> None:
        """Called after each optimiser step (e.g. a momentum target update)."""
