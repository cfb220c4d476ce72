"""The values the store accepts, as it writes them: metric steps, keys and values, configs (as they read
back from JSON), dataset paths."""

import json
import math
from pathlib import Path, PurePath
from typing import Mapping

import numpy as np

MAX_KEY_LENGTH = 128


def as_step(step) -> int:
    if isinstance(step, (bool, np.bool_)):
        raise ValueError(f"metric step must be an integer, got {step!r}")
    try:
        as_int = int(step)
    except (TypeError, ValueError):
        raise ValueError(f"metric step must be an integer, got {step!r}") from None
    if as_int != step:
        raise ValueError(f"metric step must be an integer, got {step!r}")
    return as_int


def as_key(key) -> str:
    if not isinstance(key, str) or not key or len(key) > MAX_KEY_LENGTH:
        raise ValueError(f"metric key must be a non-empty string of at most {MAX_KEY_LENGTH} "
                         f"characters, got {key!r}")
    return key


def as_value(key, value) -> float:
    try:
        number = float(value)  # numbers, numpy scalars, 0-d arrays and tensors
    except (TypeError, ValueError):
        raise ValueError(f"metric {key!r} must be a number, got {value!r}") from None
    if not math.isfinite(number):
        raise ValueError(f"metric {key!r} is {number}; only finite values are stored")
    return number


def json_default(value):
    if isinstance(value, PurePath):
        return str(value)
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (set, frozenset)):
        return sorted(value)
    raise TypeError(f"config value {value!r} of type {type(value).__name__} is not JSON-serialisable")


def normalize_config(config: Mapping) -> dict:
    """The config as it will read back from the database (JSON types, finite numbers)."""
    if not isinstance(config, Mapping):
        raise TypeError(f"config must be a mapping, got {type(config).__name__}")
    try:
        text = json.dumps(dict(config), default=json_default, allow_nan=False)
    except ValueError as err:
        raise ValueError(f"config holds a non-finite number: {err}") from None
    return json.loads(text)


def dataset_path(path) -> str:
    return str(Path(path).expanduser().resolve())
