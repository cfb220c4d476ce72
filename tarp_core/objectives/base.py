"""The interface every pretraining objective implements (see DESIGN.md "Objective").

An objective is an `nn.Module` holding the shared `encoder` and its own heads. It
declares what its batches must hold (`requires`, checked against the data before a
run starts), what to ask the sampler for (`sample_kwargs`), which batch entries are
images to augment (`image_keys`), and computes `loss(batch) -> (loss, metrics)`.
The shared trainer (trainer.py) does everything else.

Its hyperparameters are declared on the class, the one place their defaults live: `Args`, a
frozen dataclass of typed fields (an `ObjectiveArgs`; the method's own keys, layered over
config.PRETRAIN), and `suite_defaults` (suite name -> the values that differ on that suite, each
checked against its declaration when the class is defined). `defaults` is derived from `Args`.
`objectives.pretrain_config` resolves them for a run; `self.config` is the given config over the same
defaults (the dict the run records) and `self.args` its method keys, typed and checked, so an objective
reads `self.args.loss` and never repeats a default. A plug-in may declare plain `defaults` instead (a
key typed by its value and ranged by its name, tarp_core.hyperparameters.BY_NAME); it has no `args`
and reads `self.config[key]`.
"""

from dataclasses import dataclass
from typing import ClassVar, Dict, FrozenSet, Mapping, Optional, Tuple

import torch
from torch import nn

from tarp_core.config import PRETRAIN, PRETRAIN_COMMON, PretrainArgs
from tarp_core.data.offline import DataInfo
from tarp_core.hyperparameters import Args, Hyperparameter, declarations, declare, defaults as defaults_of, whole
from tarp_core.nets.encoder import ConvEncoder


def augment_shift(default: int, help: str):
    """The `augment.shift` field of an objective's Args (each method sets its own padding)."""
    return declare(whole(default, help), key="augment.shift")


@dataclass(frozen=True)
class ObjectiveArgs(Args):
    """The base of an objective's hyperparameters: a method's own keys are the fields of a subclass (with
    its PREFIX, "bc.", "vae.", ...); each method sets its own random-shift padding."""

    augment_shift: int = augment_shift(0, "random-shift padding in pixels of the batch's images (0: none)")


class Objective(nn.Module):
    name: str = ""
    requires: FrozenSet[str] = frozenset()   # of "actions", "rewards"
    image_keys: Tuple[str, ...] = ("obs",)    # batch entries the trainer augments
    headline: str = ""                        # metric shown beside the loss on the progress bar
    Args: ClassVar[Optional[type]] = None     # the method's hyperparameters, typed (an ObjectiveArgs)
    defaults: ClassVar[Dict] = {}             # their default values (from Args; a plug-in may write them plainly)
    suite_defaults: ClassVar[Dict[str, Dict]] = {}  # suite -> values that differ there from `defaults`

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if cls.__dict__.get("Args") is not None:
            if "defaults" in cls.__dict__:
                raise TypeError(f"{cls.__name__}: declare its hyperparameters in Args or in defaults, not both")
            cls.defaults = defaults_of(cls.Args.table())
        table = {**PRETRAIN, **cls.hyperparameter_table()}
        for suite, values in cls.suite_defaults.items():
            for key, value in values.items():
                if key not in table:
                    raise TypeError(f"{cls.__name__}.suite_defaults[{suite!r}]: {key} is not a hyperparameter of it")
                table[key].check(key, value)

    def __init__(self, config: Dict, info: DataInfo, encoder: Optional[ConvEncoder] = None):
        super().__init__()
        self.config = self.with_defaults(config)
        self.common = PretrainArgs.of(self.config)  # the keys every method shares: hidden, latent, augment.shift
        self.args = self.Args.of(self.config) if self.Args is not None else None
        self.info = info
        self.latent = self.common.latent
        self.encoder = encoder if encoder is not None else ConvEncoder(
            image_size=info.image_size, in_channels=info.channels * info.frame_stack,
            latent=self.latent, frame_stack=info.frame_stack)

    @classmethod
    def hyperparameters(cls, suite: Optional[str] = None) -> Dict:
        """The method's own keys and their defaults on `suite` (without the common ones)."""
        return {**cls.defaults, **cls.suite_defaults.get(suite, {})}

    @classmethod
    def hyperparameter_table(cls) -> Dict[str, Hyperparameter]:
        """{key: Hyperparameter} of the method's own keys: its Args', and any plain default beside them (a
        plug-in's, declared by its value)."""
        return {**declarations(cls.defaults), **(cls.Args.table() if cls.Args is not None else {})}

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
        return self.common.augment_shift, 1.0

    def loss(self, batch: Dict[str, torch.Tensor]) -> Tuple[torch.Tensor, Dict[str, float]]:
        raise NotImplementedError

    def checkpoint_extras(self) -> Dict:
        """Entries the encoder checkpoint carries besides the encoder (e.g. a pretrained policy head)."""
        return {}

    def after_step(self) -> None:
        """Called after each optimiser step (e.g. a momentum target update)."""
