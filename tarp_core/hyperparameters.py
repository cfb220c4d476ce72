"""A hyperparameter declared once: its default, type, range or choices, and what it means.

Each component declares its hyperparameters once, as a frozen dataclass of typed fields (CleanRL's Args,
one per algorithm), each field `declare`d with its Hyperparameter:

    @dataclass(frozen=True)
    class SACArgs(Args):
        PREFIX: ClassVar[str] = "sac."
        lr: float = declare(rate(3e-4))          # config key "sac.lr"

`SACArgs.table()` is its table, {dotted key: Hyperparameter}; `defaults(table)` the dict a run records
(the store keeps dicts); `apply_overrides` maps `--set key=value` onto the table, refusing an unknown
key, a value of the wrong type, outside the range or not among the choices, in one line, before any run
is recorded; a learner reads its config through `SACArgs.of(config)`, typed. tarp_core.config declares
SAC, SAC transfers, the transfer loop, SQIL, PPO, experts and pretraining's common keys;
tarp_core.analysis.probe the probe.

Each built-in objective declares its keys the same way (`Objective.Args`, an ObjectiveArgs). A plug-in
may give plain defaults instead (`Objective.defaults`): such a key takes its type from its default and
its range from its name (`BY_NAME`: every `*.batch_size` counts at least 1, every `*.tau` lies in
(0, 1]).
This module imports nothing of tarp's but its errors.
"""

import ast
import math
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar, Dict, Iterable, Mapping, Optional, Tuple

from tarp_core.errors import BadInput, unknown


@dataclass(frozen=True)
class Hyperparameter:
    default: Any
    type: type                      # int, float, bool or str
    low: Optional[float] = None     # the range of a number; None: unbounded on that side
    high: Optional[float] = None
    low_open: bool = False          # True: the low end itself is refused (a positive rate)
    high_open: bool = False         # True: the high end itself is refused
    optional: bool = False          # None is a value too ("no cap", "at each evaluation")
    choices: Tuple = ()             # the values a string may take
    help: str = ""

    def check(self, key: str, value):
        """`value` as this hyperparameter's type (an int for a float is a float, a whole float for an int
        an int), or BadInput naming what it expects."""
        if value is None:
            if self.optional:
                return None
            raise BadInput(f"hyperparameter {key} expects {self.describe()}, got None")
        if self.type is bool:
            if not isinstance(value, bool):
                raise BadInput(f"hyperparameter {key} expects true/false (True or False), got {value!r}")
            return value
        if self.type in (int, float):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise BadInput(f"hyperparameter {key} expects {self.describe()}, got {value!r}")
            if self.type is int and isinstance(value, float):
                if not value.is_integer():
                    raise BadInput(f"hyperparameter {key} expects a whole number, got {value!r}")
                value = int(value)
            value = float(value) if self.type is float else value
            if not self._in_range(value):
                raise BadInput(f"hyperparameter {key} must be {self._range()}, got {value!r}")
            return value
        if not isinstance(value, str):
            raise BadInput(f"hyperparameter {key} expects {self.describe()}, got {value!r}")
        if self.choices and value not in self.choices:
            raise unknown(key, value, self.choices)
        return value

    def _in_range(self, value) -> bool:
        if isinstance(value, float) and math.isnan(value):
            return False
        if self.low is not None and (value < self.low or (value == self.low and self.low_open)):
            return False
        return self.high is None or value < self.high or (value == self.high and not self.high_open)

    def _range(self) -> str:
        parts = []
        if self.low is not None:
            parts.append(f"> {_number(self.low)}" if self.low_open else f">= {_number(self.low)}")
        if self.high is not None:
            parts.append(f"< {_number(self.high)}" if self.high_open else f"<= {_number(self.high)}")
        return " and ".join(parts)

    def describe(self) -> str:
        """What a value must be, in a few words: "a whole number >= 1, or None"."""
        if self.choices:
            text = "one of " + ", ".join(self.choices)
        else:
            text = {int: "a whole number", float: "a number", bool: "true/false", str: "a string"}[self.type]
            if self.type in (int, float) and self._range():
                text += " " + self._range()
        return text + (", or None" if self.optional else "")


def _number(x: float) -> str:
    return str(int(x)) if float(x).is_integer() else str(x)


# Declaring helpers: the usual kinds of hyperparameter.
def count(default, help: str = "", optional: bool = False) -> Hyperparameter:
    """A whole number >= 1 (steps, sizes, intervals)."""
    return Hyperparameter(default, int, low=1, optional=optional, help=help)


def whole(default, help: str = "", optional: bool = False) -> Hyperparameter:
    """A whole number >= 0 (seeds, warm-up steps, a shift in pixels)."""
    return Hyperparameter(default, int, low=0, optional=optional, help=help)


def rate(default, help: str = "") -> Hyperparameter:
    """A number > 0 (learning rates, temperatures)."""
    return Hyperparameter(default, float, low=0, low_open=True, help=help)


def weight(default, help: str = "", optional: bool = False) -> Hyperparameter:
    """A number >= 0 (loss weights, coefficients)."""
    return Hyperparameter(default, float, low=0, optional=optional, help=help)


def fraction(default, help: str = "") -> Hyperparameter:
    """A number in (0, 1] (discounts, Polyak rates, shares)."""
    return Hyperparameter(default, float, low=0, high=1, low_open=True, help=help)


def probability(default, help: str = "") -> Hyperparameter:
    """A number in [0, 1]."""
    return Hyperparameter(default, float, low=0, high=1, help=help)


def choice(default: str, choices: Iterable[str], help: str = "") -> Hyperparameter:
    return Hyperparameter(default, str, choices=tuple(choices), help=help)


def flag(default: bool, help: str = "") -> Hyperparameter:
    return Hyperparameter(default, bool, help=help)


def text(default: str, help: str = "") -> Hyperparameter:
    return Hyperparameter(default, str, help=help)


def declare(declaration: Hyperparameter, key: Optional[str] = None):
    """A field of an Args dataclass, declared by `declaration` (the field's default is its default); `key`
    its config key where that is not PREFIX + the field's name (a dotted one: "augment.shift")."""
    return field(default=declaration.default, metadata={"declaration": declaration, "key": key})


class Args:
    """The base of a component's typed hyperparameters (a frozen dataclass of `declare`d fields)."""

    PREFIX: ClassVar[str] = ""  # what the config keys of its fields start with

    @classmethod
    def _keyed(cls):
        return [(f, f.metadata.get("key") or cls.PREFIX + f.name) for f in fields(cls)]

    @classmethod
    def table(cls) -> Dict[str, Hyperparameter]:
        """{config key: Hyperparameter} of the fields, in their order."""
        return {key: f.metadata["declaration"] for f, key in cls._keyed()}

    @classmethod
    def of(cls, config: Mapping):
        """The fields read from `config`, each checked against its declaration; a key the config lacks takes
        its declared default (the one place defaults live; a resumed older run gets the value it had from
        tarp_core.store.keys.with_legacy_values first)."""
        return cls(**{f.name: f.metadata["declaration"].check(key, config.get(key, f.default))
                      for f, key in cls._keyed()})


# The ranges of an objective's plain defaults, by the last part of their name.
BY_NAME = {
    **dict.fromkeys(("steps", "batch_size", "buffer_size", "eval_every", "eval_episodes", "hidden", "layers",
                     "latent", "log_every", "update_every", "target_update_interval", "actor_update_interval",
                     "epochs", "horizon", "context", "threads", "episode_steps", "eval_episode_steps", "z",
                     "rnn_hidden", "lstm_hidden", "embedding", "projection", "action_samples", "sequence"),
                    dict(low=1)),
    **dict.fromkeys(("lr", "encoder_lr", "beta_lr", "initial_temperature", "target_kl", "beta", "initial_beta",
                     "max_grad_norm", "clip", "min_sigma", "max_sigma", "target_entropy_scale"),
                    dict(low=0, low_open=True)),
    **dict.fromkeys(("initial_steps", "seed", "checkpoint_every", "shift", "temporal_shift", "alpha",
                     "entropy_coef", "value_coef", "reward_weight", "weight"), dict(low=0)),
    **dict.fromkeys(("gamma", "tau", "encoder_tau", "target_tau", "gae_lambda", "demo_fraction"),
                    dict(low=0, high=1, low_open=True)),
    "shift_probability": dict(low=0, high=1),
}


def declared(key: str, value) -> Hyperparameter:
    """`value` itself when it is a Hyperparameter; else the declaration of a plain default: its type,
    and for a number the range of its name (BY_NAME)."""
    if isinstance(value, Hyperparameter):
        return value
    if value is None:
        raise TypeError(f"hyperparameter {key}: a default of None needs a Hyperparameter (its type)")
    kind = type(value)
    if kind not in (int, float, bool, str):
        raise TypeError(f"hyperparameter {key}: a default of type {kind.__name__} (int, float, bool or str)")
    bounds = BY_NAME.get(key.rsplit(".", 1)[-1], {}) if kind in (int, float) else {}
    return Hyperparameter(value, kind, **bounds)


def defaults(table: Mapping) -> Dict:
    """{key: default} of a table of declarations (or plain defaults): what a run records."""
    return {key: (value.default if isinstance(value, Hyperparameter) else value) for key, value in table.items()}


def declarations(table: Mapping) -> Dict[str, Hyperparameter]:
    return {key: declared(key, value) for key, value in table.items()}


def parse_overrides(pairs: Iterable[str]) -> Dict:
    """Parse `key=value` strings; values are Python literals where they parse, else strings."""
    out = {}
    for pair in pairs:
        if "=" not in pair:
            raise BadInput(f"--set expects key=value, got {pair!r}")
        key, raw = pair.split("=", 1)
        try:
            value = ast.literal_eval(raw)
        except (ValueError, SyntaxError):
            value = raw
        out[key.strip()] = value
    return out


def apply_overrides(config: Dict, overrides: Mapping, declaring: Optional[Mapping] = None) -> Dict:
    """`config` with `overrides` applied, each checked against its declaration (`declaring`: the
    component tables, Hyperparameter values or plain defaults; default: `config`'s own values as plain
    defaults): an unknown key or a bad value is a BadInput naming what it expects."""
    config = dict(config)
    table = dict(config if declaring is None else declaring)
    for key, value in overrides.items():
        if key not in config or key not in table:
            raise unknown("hyperparameter", key, sorted(k for k in config if k in table))
        config[key] = declared(key, table[key]).check(key, value)
    return config
