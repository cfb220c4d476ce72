"""Pretraining objectives and their registry: a new method is one module plus one line here, or an
installed plug-in declaring an entry point in the group `tarp.objectives` (tarp_core.plugins)."""

from typing import Dict, Mapping, MutableMapping, Optional, Type

import torch

from tarp_core.config import PRETRAIN, PRETRAIN_COMMON
from tarp_core.hyperparameters import apply_overrides
from tarp_core.data.offline import DataInfo
from tarp_core.errors import BadInput, unknown
from tarp_core.objectives.atc import ATC
from tarp_core.objectives.base import Objective
from tarp_core.objectives.policy_bc import PolicyBC
from tarp_core.objectives.tarp_bc import TarpBC
from tarp_core.objectives.tarp_cql import TarpCQL
from tarp_core.objectives.tarp_v import TarpV
from tarp_core.objectives.tarp_v_bc import TarpVBC
from tarp_core.objectives.pred_o import PredO
from tarp_core.objectives.pred_ro import PredRO
from tarp_core.objectives.tarp_bisim import TarpBisim
from tarp_core.objectives.vae import VAE
from tarp_core.plugins import OBJECTIVES_GROUP, PluginError, PluginRegistry


def _accept(name: str, obj, origin: str) -> Type[Objective]:
    """A plug-in's objective: an Objective subclass whose `name` is its entry point's name."""
    if not (isinstance(obj, type) and issubclass(obj, Objective)):
        raise PluginError(f"{origin} is not a subclass of tarp_core.objectives.Objective")
    if obj.name != name:
        raise PluginError(f"{origin}: the class's name is {obj.name!r}; it must be the entry point's, {name!r}")
    return obj


OBJECTIVES: MutableMapping[str, Type[Objective]] = PluginRegistry(OBJECTIVES_GROUP, _accept)
OBJECTIVES.update({
    "atc": ATC,
    "tarp-bc": TarpBC,
    "tarp-v": TarpV,
    "tarp-v+bc": TarpVBC,
    "tarp-cql": TarpCQL,
    "vae": VAE,
    "pred-o": PredO,
    "pred-r+o": PredRO,
    "tarp-bisim": TarpBisim,
    "policy-bc": PolicyBC,      # the policy-transfer baseline's pretraining
})


def check_method(method: str) -> Type[Objective]:
    if method not in OBJECTIVES:
        raise unknown("method", method, sorted(OBJECTIVES))
    return OBJECTIVES[method]


def pretrain_config(method: str, suite: str, overrides: Optional[Mapping] = None) -> Dict:
    """config.PRETRAIN's defaults, then the method class's defaults and its values for `suite`, then
    `overrides` (each checked against its declaration: config.PRETRAIN's or the objective's Args);
    "method" and "suite" are recorded beside them and cannot be --set."""
    objective = check_method(method)
    base = {**PRETRAIN_COMMON, **objective.hyperparameters(suite)}
    config = apply_overrides(base, overrides or {}, {**PRETRAIN, **objective.hyperparameter_table()})
    return {**config, "method": method, "suite": suite}


def usable_methods(info: DataInfo):
    """The registered methods that can train on data described by `info`."""
    return [name for name, cls in sorted(OBJECTIVES.items()) if cls.unmet(info) is None]


def make_objective(method: str, config: Dict, data_info: DataInfo) -> Objective:
    """Build `method`'s objective for this data, its weights initialised from config["seed"].

    BadInput for an unknown method, or for data that lacks what the method needs (naming
    the files and the methods that could use them).
    """
    cls = check_method(method)
    problem = cls.unmet(data_info)
    if problem:
        pronoun = "it" if len(data_info.files) == 1 else "them"
        raise BadInput(f"{problem}; methods that can use {pronoun}: {', '.join(usable_methods(data_info))}")
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(config.get("seed", 0)))
        return cls(config, data_info)


__all__ = ["OBJECTIVES", "Objective", "check_method", "make_objective", "usable_methods"]
