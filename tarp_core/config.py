"""Hyperparameter presets: the paper's appendix D values, kept here and on the objective classes.

A config is a flat dict of dotted keys (e.g. "sac.batch_size"). `tarp_core.objectives.pretrain_config`
layers common -> method -> suite values (the method's and its suite values declared on its
objective class), `sac_config` common -> suite -> size preset, then the user's
`--set key=value` overrides (unknown keys refused); the result is the dict the run records
in the store.
"""

import ast
from typing import Dict, Iterable, Mapping, Optional

from tarp_core.errors import BadInput, unknown

# Pretraining (appendix D, "Hyperparameters for pre-training").
PRETRAIN_COMMON = {
    "batch_size": 128,
    "lr": 1e-4,
    "hidden": 256,            # per-task MLP heads
    "latent": 256,            # encoder output size
    "steps": 20000,
    "checkpoint_every": 2000,
    "log_every": 100,
    "augment.shift": 4,       # random-shift padding in pixels (DrQ-style) applied on the batch
    "seed": 0,
    "threads": 1,             # torch threads: 2 wait on each other when another job holds a core (docs/results.md)
    "device": "cpu",          # auto | cpu | cuda[:N]: where the networks and batches live
    "allow_target_data": False,  # True: pretraining may read data of the suite's target tasks (refused otherwise)
    "sampling": "task",       # task: a uniform task, then one of its steps (equal task weights); step: uniform steps
}

# The per-method values (and their per-suite differences, appendix D tables "TARP-BC", "TARP-Bisim",
# "VAE", "Pred-S", "CQL") are declared on each objective's class, `defaults` and `suite_defaults`
# (tarp_core/objectives/*.py; a plug-in's on its own class), and layered over PRETRAIN_COMMON by
# tarp_core.objectives.pretrain_config.

# Downstream SAC (appendix D tables "Common SAC" and "Distracting DMControl and MetaWorld SAC").
SAC_COMMON = {
    "sac.lr": 3e-4,
    "sac.gamma": 0.99,
    "sac.hidden": 1024,
    "sac.layers": 2,
    "sac.tau": 0.005,
    "sac.target_entropy_scale": 1.0,    # target entropy = -scale * dim(A)
    "sac.batch_size": 256,
    "sac.initial_steps": 5000,
    "sac.buffer_size": 100000,
    "sac.target_update_interval": 1,
    "sac.actor_update_interval": 1,
    "sac.update_every": 1,
    "sac.initial_temperature": 1.0,
    "sac.encoder_lr": 3e-4,             # used when the encoder is trained (finetune, scratch)
}

SAC_SUITE = {
    "dmc": {"sac.batch_size": 256, "sac.initial_steps": 5000, "sac.initial_temperature": 1.0},
    "metaworld": {"sac.batch_size": 256, "sac.initial_steps": 5000, "sac.initial_temperature": 1.0},
    "driving": {"sac.batch_size": 128, "sac.initial_steps": 3000, "sac.initial_temperature": 0.1,
                "sac.target_update_interval": 2, "sac.actor_update_interval": 2, "sac.update_every": 2},
}

# Size presets: "paper" is appendix D; "small" fits 2 CPU cores (256-wide MLPs, DESIGN.md).
SAC_SIZE = {
    "paper": {},
    "small": {"sac.hidden": 256, "sac.batch_size": 128, "sac.initial_steps": 2000, "sac.initial_temperature": 0.1,
              "sac.update_every": 2},
}

# What SAC transfers add to SAC_COMMON (state-based experts have no encoder to augment).
SAC_TRANSFER = {
    "sac.encoder_tau": 0.05,  # soft-update rate of a trained encoder's target copy (SAC-AE, DrQ; the paper's code)
    "sac.augment": "shift",   # an encoder trained by RL sees random shifts (DrQ, pad 4 px); none: off.
                              # Frozen encoders and the oracle see none (tarp_core.runs.transfer).
}

TRANSFER_COMMON = {
    "steps": 100000,          # environment steps (agent steps x action repeat)
    "eval_every": 10000,      # environment steps between evaluations
    "eval_episodes": 5,
    "episode_steps": None,    # cap on agent steps per episode (None: the env's own limit; quick runs)
    "eval_episode_steps": None,  # cap on agent steps per evaluation episode (None: as episode_steps)
    "checkpoint_every": None, # environment steps between resumable checkpoints (None: at each evaluation)
    "log_every": 500,         # agent steps between logged learner metrics (losses, alpha)
    "size": "small",
}

# State-based SAC experts (data collection policies).
EXPERT = {
    "sac.hidden": 256,
    "sac.layers": 2,
    "sac.batch_size": 256,
    "sac.initial_steps": 5000,
    "sac.initial_temperature": 0.1,
    "steps": 200000,
    "eval_every": 10000,
    "eval_episodes": 5,
    "stop_at_return": None,   # stop once every task's evaluated return reaches this
}


def _merge(*layers: Mapping) -> Dict:
    out: Dict = {}
    for layer in layers:
        out.update(layer)
    return out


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


# The ranges of the hyperparameters, by the last part of their name (sac.batch_size and batch_size alike):
# a value outside is refused before any run is recorded, not deep in torch or as a division by zero.
# (lowest, highest, whether the lowest is allowed); None where a key may be None (no cap, "at each eval").
_AT_LEAST_ONE = (1, None, True)
_POSITIVE = (0, None, False)
_NON_NEGATIVE = (0, None, True)
_UNIT = (0, 1, False)  # in (0, 1]
RANGES = {
    **dict.fromkeys(("steps", "batch_size", "buffer_size", "eval_every", "eval_episodes", "hidden", "layers",
                     "latent", "log_every", "update_every", "target_update_interval", "actor_update_interval",
                     "epochs", "horizon", "context", "threads", "episode_steps", "eval_episode_steps", "z",
                     "rnn_hidden", "lstm_hidden", "embedding", "projection", "action_samples", "sequence"),
                    _AT_LEAST_ONE),
    **dict.fromkeys(("lr", "encoder_lr", "beta_lr", "initial_temperature", "target_kl", "beta", "initial_beta",
                     "max_grad_norm", "clip", "min_sigma", "max_sigma", "target_entropy_scale"), _POSITIVE),
    **dict.fromkeys(("initial_steps", "seed", "checkpoint_every", "shift", "temporal_shift", "alpha",
                     "entropy_coef", "value_coef", "reward_weight", "weight"), _NON_NEGATIVE),
    **dict.fromkeys(("gamma", "tau", "encoder_tau", "target_tau", "gae_lambda", "demo_fraction"), _UNIT),
    "shift_probability": (0, 1, True),
}


def check_range(key: str, value) -> None:
    """BadInput (one line) when `value` lies outside the range of hyperparameter `key` (RANGES)."""
    bounds = RANGES.get(key.rsplit(".", 1)[-1])
    if bounds is None or value is None or isinstance(value, bool) or not isinstance(value, (int, float)):
        return
    low, high, closed = bounds
    if (value < low or (value == low and not closed)) or (high is not None and value > high) or value != value:
        lowest = f">= {low}" if closed else f"> {low}"
        raise BadInput(f"hyperparameter {key} must be {lowest}" + (f" and <= {high}" if high is not None else "")
                       + f", got {value!r}")


def apply_overrides(config: Dict, overrides: Mapping) -> Dict:
    """Return config with overrides applied; an unknown key, a value of the wrong type or one outside the
    key's range (RANGES) is a BadInput naming what it expects."""
    config = dict(config)
    for key, value in overrides.items():
        if key not in config:
            raise unknown("hyperparameter", key, sorted(config))
        old = config[key]
        if isinstance(old, bool) and not isinstance(value, bool):
            raise BadInput(f"hyperparameter {key} expects true/false (True or False), got {value!r}")
        if isinstance(old, (int, float)) and not isinstance(old, bool) and not isinstance(value, (int, float)):
            raise BadInput(f"hyperparameter {key} expects a number, got {value!r}")
        if isinstance(old, int) and not isinstance(old, bool) and isinstance(value, float):
            if not value.is_integer():
                raise BadInput(f"hyperparameter {key} expects a whole number, got {value!r}")
            value = int(value)
        if isinstance(old, float) and isinstance(value, int):
            value = float(value)
        check_range(key, value)
        config[key] = value
    return config


def sac_config(suite: str, size: str = "small", overrides: Optional[Mapping] = None) -> Dict:
    if size not in SAC_SIZE:
        raise unknown("size preset", size, sorted(SAC_SIZE))
    base = _merge(SAC_COMMON, SAC_SUITE.get(suite, {}), SAC_SIZE[size], SAC_TRANSFER, TRANSFER_COMMON,
                  {"size": size})
    config = apply_overrides(base, overrides or {})
    if config["sac.augment"] not in SAC_AUGMENTS:
        raise unknown("sac.augment", config["sac.augment"], SAC_AUGMENTS)
    return config


SAC_AUGMENTS = ("shift", "none")


# SQIL (Reddy et al. 2019) on the downstream SAC: the paper (figure 7c) lists no SQIL values of its own;
# Reddy et al. balance every batch between demonstrations and the agent's replay.
SQIL_COMMON = {
    "sqil.demo_fraction": 0.5,          # share of each update batch drawn from the demonstrations
}


def sqil_config(suite: str, size: str = "small", overrides: Optional[Mapping] = None) -> Dict:
    """sac_config plus the SQIL keys (overrides may name either)."""
    return apply_overrides(_merge(sac_config(suite, size), SQIL_COMMON), overrides or {})


def expert_config(overrides: Optional[Mapping] = None) -> Dict:
    return apply_overrides(_merge(SAC_COMMON, EXPERT), overrides or {})


# Downstream PPO for discrete actions (appendix D table "ViZDoom PPO"; clip, value and gradient
# terms are the usual PPO values, the paper does not list them).
PPO_COMMON = {
    "ppo.lr": 3e-4,
    "ppo.epochs": 10,
    "ppo.buffer_size": 2048,          # steps per rollout
    "ppo.batch_size": 256,            # minibatch
    "ppo.gae_lambda": 0.95,
    "ppo.entropy_coef": 4e-3,
    "ppo.gamma": 0.99,
    "ppo.hidden": 256,                # policy and value MLPs: one hidden layer of 256, ReLU
    "ppo.layers": 1,
    "ppo.clip": 0.2,
    "ppo.value_coef": 0.5,
    "ppo.max_grad_norm": 0.5,
    "ppo.normalize_advantage": True,
    "ppo.encoder_lr": 3e-4,           # used when the encoder is trained (finetune, scratch)
    "ppo.deterministic_eval": False,  # evaluate by sampling (seeded); argmax policies tend to spin in place
    "episode_steps": None,            # cap on agent steps per episode (None: the env's own limit)
}

# Size presets, as for SAC: the paper's PPO (one 256-wide layer, 80 minibatches per 2048 steps)
# already fits 2 CPU cores, so "small" keeps it.
PPO_SIZE = {
    "paper": {},
    "small": {},
}


def ppo_config(suite: str, size: str = "small", overrides: Optional[Mapping] = None) -> Dict:
    if size not in PPO_SIZE:
        raise unknown("size preset", size, sorted(PPO_SIZE))
    base = _merge(PPO_COMMON, PPO_SIZE[size], TRANSFER_COMMON, {"size": size})
    return apply_overrides(base, overrides or {})
