"""Hyperparameter presets: the paper's appendix D values, kept in this one place.

A config is a flat dict of dotted keys (e.g. "sac.batch_size"). `pretrain_config`
layers common -> method -> suite values, `sac_config` common -> suite -> size preset,
then the user's `--set key=value` overrides (unknown keys refused); the result is
the dict the run records in the store.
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

PRETRAIN_METHOD = {
    "atc": {
        "atc.temporal_shift": 3,        # positive = frame t+3 (appendix D)
        "atc.shift_probability": 1.0,   # random shift always applied
        "atc.target_tau": 0.01,         # momentum target encoder update
        "atc.projection": 128,
        "augment.shift": 4,
    },
    "tarp-bc": {
        "bc.loss": "mse",               # mse | gaussian
        "bc.sequence": 1,               # >1: an LSTM predicts that many future actions
        "bc.lstm_hidden": 512,
        "augment.shift": 0,
    },
    "tarp-v": {
        "value.gamma": 0.4,             # discount of the regressed return (all suites)
        "augment.shift": 0,
    },
    "tarp-v+bc": {
        "value.gamma": 0.4,             # value heads on the files with rewards
        "bc.loss": "mse",               # BC heads on the demonstration-only files
        "bc.sequence": 1,
        "bc.lstm_hidden": 512,
        "augment.shift": 0,
    },
    "tarp-cql": {
        "cql.alpha": 3.0,               # CQL regulariser weight (dmc and driving; 1 on doom)
        "cql.action_samples": 1,        # uniform, pi(.|s) and pi(.|s') actions each in the logsumexp
        "cql.gamma": 0.99,              # SAC discount
        "cql.tau": 0.005,               # Polyak rate of the target Q heads
        "cql.initial_temperature": 1.0, # entropy temperature, tuned towards -scale * dim(A)
        "cql.target_entropy_scale": 1.0,
        "cql.layers": 1,                # hidden layers of the policy and Q heads (width "hidden")
        "augment.shift": 4,             # obs and next_obs shifted independently (DrQ)
    },
    "vae": {
        "vae.beta_mode": "learned",     # learned: beta by dual gradient descent toward target_kl (the paper's code)
        "vae.target_kl": 100.0,         # beta constraint (dmc): target per-dimension mean KL (learned mode)
        "vae.beta": 100.0,              # fixed mode only: KL summed over z weighted 1/beta vs summed pixel error
        "vae.beta_lr": 3e-4,            # learned mode: RAdam step of log beta
        "vae.initial_beta": 1.0,
        "augment.shift": 0,
    },
    "pred-o": {
        "pred.beta_mode": "learned",    # as vae.beta_mode
        "pred.target_kl": 50.0,         # beta constraint (dmc): target per-dimension mean KL (learned mode)
        "pred.beta": 50.0,              # fixed mode only, same convention as vae.beta
        "pred.beta_lr": 3e-4,
        "pred.initial_beta": 1.0,
        "pred.horizon": 6,              # predicted future frames (dmc)
        "pred.z": 32,                   # stochastic latent per step (SVG-LP)
        "pred.rnn_hidden": 256,         # posterior, prior and predictor LSTMs
        "augment.shift": 0,
    },
    "pred-r+o": {
        "pred.beta_mode": "learned",
        "pred.target_kl": 50.0,
        "pred.beta": 50.0,
        "pred.beta_lr": 3e-4,
        "pred.initial_beta": 1.0,
        "pred.horizon": 6,
        "pred.z": 32,
        "pred.rnn_hidden": 256,
        "pred.reward_weight": 1.0,      # reward MSE added to the per-pixel video loss
        "augment.shift": 0,
    },
    "policy-bc": {                      # the policy-transfer baseline: one SAC actor on all tasks' data
        "policy.hidden": 256,           # must match the downstream sac.hidden (--size small: 256)
        "policy.layers": 2,             # and sac.layers
        "augment.shift": 0,
    },
    "tarp-bisim": {
        "bisim.weight": 0.1,            # bisimulation loss weight (dmc)
        "bisim.reward_weight": 1.0,     # reward prediction loss weight
        "bisim.gamma": 0.99,            # discount of the bisimulation metric
        "bisim.embedding": 50,          # per-task embedding size (DBC)
        "bisim.target_tau": 0.05,       # momentum target encoder and heads
        "bisim.min_sigma": 1e-4,        # transition model sigma range (DBC)
        "bisim.max_sigma": 10.0,
        "augment.shift": 0,
    },
}

# Per-suite pretraining values (appendix D tables "TARP-BC", "TARP-Bisim", "VAE", "Pred-S", "CQL"):
# suite -> method -> values layered over PRETRAIN_METHOD. dmc and metaworld use the method presets.
PRETRAIN_SUITE = {
    "driving": {
        "tarp-bc": {"bc.sequence": 8},          # the LSTM (512) predicting 8-step action sequences
        "tarp-v+bc": {"bc.sequence": 8},
        "tarp-bisim": {"bisim.weight": 0.01},
        "vae": {"vae.target_kl": 10.0, "vae.beta": 10.0},
        "pred-o": {"pred.target_kl": 5.0, "pred.beta": 5.0, "pred.horizon": 8},
        "pred-r+o": {"pred.target_kl": 5.0, "pred.beta": 5.0, "pred.horizon": 8},
    },
    "doom": {
        "tarp-cql": {"cql.alpha": 1.0},
        "tarp-bisim": {"bisim.weight": 10.0},
        "pred-o": {"pred.target_kl": 10.0, "pred.beta": 10.0},
        "pred-r+o": {"pred.target_kl": 10.0, "pred.beta": 10.0},
    },
}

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


def apply_overrides(config: Dict, overrides: Mapping) -> Dict:
    """Return config with overrides applied; an unknown key is a BadInput naming the known ones."""
    config = dict(config)
    for key, value in overrides.items():
        if key not in config:
            raise unknown("hyperparameter", key, sorted(config))
        old = config[key]
        if isinstance(old, bool) and not isinstance(value, bool):
            raise BadInput(f"hyperparameter {key} expects true/false (True or False), got {value!r}")
        if isinstance(old, (int, float)) and not isinstance(old, bool) and not isinstance(value, (int, float)):
            raise BadInput(f"hyperparameter {key} expects a number, got {value!r}")
        if isinstance(old, float) and isinstance(value, int):
            value = float(value)
        config[key] = value
    return config


def pretrain_config(method: str, suite: str, overrides: Optional[Mapping] = None) -> Dict:
    if method not in PRETRAIN_METHOD:
        raise unknown("method", method, sorted(PRETRAIN_METHOD))
    base = _merge(PRETRAIN_COMMON, PRETRAIN_METHOD[method], PRETRAIN_SUITE.get(suite, {}).get(method, {}),
                  {"method": method, "suite": suite})
    return apply_overrides(base, overrides or {})


def sac_config(suite: str, size: str = "small", overrides: Optional[Mapping] = None) -> Dict:
    if size not in SAC_SIZE:
        raise unknown("size preset", size, sorted(SAC_SIZE))
    base = _merge(SAC_COMMON, SAC_SUITE.get(suite, {}), SAC_SIZE[size], TRANSFER_COMMON, {"size": size})
    return apply_overrides(base, overrides or {})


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
