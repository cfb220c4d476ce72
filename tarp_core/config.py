"""The hyperparameters of each component, declared once (tarp_core.hyperparameters), and their presets.

The paper's appendix D values. Each component is one frozen dataclass of typed, declared fields
(default, type, range or choices, meaning): PretrainArgs (pretraining's common keys; each objective
declares its own on its class), SACArgs, SACTransferArgs, TransferArgs (the transfer loop), SQILArgs,
PPOArgs, ExpertArgs; the tables PRETRAIN, SAC, ... are their {key: Hyperparameter}. A learner reads its
config through them (`SACArgs.of(config).batch_size`); the run records the flat dict of dotted keys
(the store's boundary), built here: presets are named dicts of values over the declarations, composed
in one order, then the user's `--set key=value` overrides, each checked against its declaration (an
unknown key, a wrong type or a value out of range is refused):

    sac_config:      SAC -> SAC_SUITE[suite] -> SAC_SIZE[size] -> SAC_TRANSFER -> TRANSFER -> --set
    sqil_config:     sac_config's layers -> SQIL -> --set
    ppo_config:      PPO -> PPO_SIZE[size] -> TRANSFER -> --set
    expert_config:   SAC -> EXPERT_SAC -> EXPERT -> --set
    pretrain_config: PRETRAIN -> the objective's defaults -> its suite_defaults[suite] -> --set
                     (tarp_core.objectives.pretrain_config)

The size preset comes after the suite's values: on driving, `--size small` sets sac.initial_steps 2000
over the appendix's 3000 (and the temperature and update interval to small's). The run's key is
computed from the recorded dict.
"""

from dataclasses import dataclass
from typing import ClassVar, Dict, Mapping, Optional

from tarp_core.errors import unknown
from tarp_core.hyperparameters import (Args, Hyperparameter, apply_overrides as _apply, choice, count, declare,
                                       defaults, flag, fraction, probability, rate, text, weight, whole)

@dataclass(frozen=True)
class PretrainArgs(Args):
    """Pretraining's common keys (appendix D, "Hyperparameters for pre-training"). The per-method values
    (and their per-suite differences, appendix D tables "TARP-BC", "TARP-Bisim", "VAE", "Pred-S", "CQL")
    are declared on each objective's class, `defaults` and `suite_defaults` (tarp_core/objectives/*.py; a
    plug-in's on its own class), and layered over PRETRAIN by tarp_core.objectives.pretrain_config."""

    PREFIX: ClassVar[str] = ""

    batch_size: int = declare(count(128))
    lr: float = declare(rate(1e-4))
    hidden: int = declare(count(256, "per-task MLP heads"))
    latent: int = declare(count(256, "encoder output size"))
    steps: int = declare(count(20000))
    checkpoint_every: int = declare(whole(2000, "steps between training checkpoints (0: only at the end)"))
    log_every: int = declare(count(100))
    augment_shift: int = declare(whole(4, "random-shift padding in pixels (DrQ-style) applied on the batch"),
                                 key="augment.shift")
    seed: int = declare(whole(0))
    threads: int = declare(count(1, "torch threads: 2 wait on each other when another job holds a core "
                                    "(docs/results.md)"))
    device: str = declare(text("cpu", "auto | cpu | cuda[:N]: where the networks and batches live"))
    allow_target_data: bool = declare(flag(False, "True: pretraining may read data of the suite's target tasks "
                                                  "(refused otherwise)"))
    sampling: str = declare(choice("task", ("task", "step"), "task: a uniform task, then one of its steps (equal "
                                                             "task weights); step: uniform steps"))
    validation: float = declare(probability(0.0, "share of each task's episodes held out of training; their "
                                                 "loss is logged as val/loss (0: none held out)"))
    validation_every: int = declare(count(1000, "steps between validation losses (and one at the end)"))


PRETRAIN = PretrainArgs.table()
PRETRAIN_COMMON = defaults(PRETRAIN)


@dataclass(frozen=True)
class SACArgs(Args):
    """Downstream SAC (appendix D tables "Common SAC" and "Distracting DMControl and MetaWorld SAC")."""

    PREFIX: ClassVar[str] = "sac."

    lr: float = declare(rate(3e-4))
    gamma: float = declare(fraction(0.99))
    hidden: int = declare(count(1024))
    layers: int = declare(count(2))
    tau: float = declare(fraction(0.005))
    target_entropy_scale: float = declare(rate(1.0, "target entropy = -scale * dim(A)"))
    batch_size: int = declare(count(256))
    initial_steps: int = declare(whole(5000, "uniform random actions before the first update"))
    buffer_size: int = declare(count(100000))
    target_update_interval: int = declare(count(1))
    actor_update_interval: int = declare(count(1))
    update_every: int = declare(count(1, "agent steps per update"))
    initial_temperature: float = declare(rate(1.0))
    encoder_lr: float = declare(rate(3e-4, "used when the encoder is trained (finetune, scratch)"))


SAC = SACArgs.table()
SAC_COMMON = defaults(SAC)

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

RL_AUGMENTS = ("shift", "none")  # what frames an encoder trained by RL sees (sac.augment, ppo.augment)


@dataclass(frozen=True)
class SACTransferArgs(Args):
    """What SAC transfers add to SAC (state-based experts train no encoder)."""

    PREFIX: ClassVar[str] = "sac."

    encoder_tau: float = declare(fraction(0.05, "soft-update rate of a trained encoder's target copy (SAC-AE, "
                                                "DrQ; the paper's code)"))
    augment: str = declare(choice("shift", RL_AUGMENTS, "an encoder trained by RL sees random shifts (DrQ, pad "
                                                         "4 px); none: off. Frozen encoders and the oracle see none "
                                                         "(tarp_core.runs.transfer)"))


SAC_TRANSFER = SACTransferArgs.table()


@dataclass(frozen=True)
class TransferArgs(Args):
    """The transfer loop, for SAC, SQIL and PPO alike ("size" is recorded beside it: the preset it ran at)."""

    PREFIX: ClassVar[str] = ""

    steps: int = declare(count(100000, "environment steps (agent steps x action repeat)"))
    eval_every: int = declare(count(10000, "environment steps between evaluations"))
    eval_episodes: int = declare(count(5))
    episode_steps: Optional[int] = declare(count(None, "cap on agent steps per episode (None: the env's own "
                                                       "limit; quick runs)", optional=True))
    eval_episode_steps: Optional[int] = declare(count(None, "cap on agent steps per evaluation episode (None: as "
                                                            "episode_steps)", optional=True))
    checkpoint_every: Optional[int] = declare(whole(None, "environment steps between resumable checkpoints (None: "
                                                          "at each evaluation)", optional=True))
    log_every: int = declare(count(500, "agent steps between logged learner metrics (losses, alpha)"))


TRANSFER = TransferArgs.table()
TRANSFER_COMMON = defaults(TRANSFER)

# State-based SAC experts (data collection policies): SAC's keys at these values, and the loop's own.
EXPERT_SAC = {"sac.hidden": 256, "sac.layers": 2, "sac.batch_size": 256, "sac.initial_steps": 5000,
              "sac.initial_temperature": 0.1}


@dataclass(frozen=True)
class ExpertArgs(Args):
    """The loop of state-based SAC experts (data collection policies)."""

    PREFIX: ClassVar[str] = ""

    steps: int = declare(count(200000))
    eval_every: int = declare(count(10000))
    eval_episodes: int = declare(count(5))
    stop_at_return: Optional[float] = declare(Hyperparameter(None, float, optional=True,
                                                             help="stop once every task's evaluated return "
                                                                  "reaches this"))


EXPERT = ExpertArgs.table()


def _merge(*layers: Mapping) -> Dict:
    out: Dict = {}
    for layer in layers:
        out.update(layer)
    return out


def _compose(declaring: Mapping, presets, overrides: Optional[Mapping], recorded: Mapping = ()) -> Dict:
    """The declarations' defaults, each preset's values over them (checked as overrides are: a preset is
    code, a bad value in one is a bug caught here), then `overrides`; `recorded` (what is not a
    hyperparameter, e.g. the size preset's name) is added last and cannot be --set."""
    config = defaults(declaring)
    for preset in presets:
        config = _apply(config, preset, declaring)
    return {**_apply(config, overrides or {}, declaring), **dict(recorded)}


def _sac_presets(suite: str, size: str) -> list:
    """The presets a transfer's SAC composes: the suite's values, then the size's."""
    if size not in SAC_SIZE:
        raise unknown("size preset", size, sorted(SAC_SIZE))
    return [SAC_SUITE.get(suite, {}), SAC_SIZE[size]]


def sac_config(suite: str, size: str = "small", overrides: Optional[Mapping] = None) -> Dict:
    return _compose({**SAC, **SAC_TRANSFER, **TRANSFER}, _sac_presets(suite, size), overrides, {"size": size})


@dataclass(frozen=True)
class SQILArgs(Args):
    """SQIL (Reddy et al. 2019) on the downstream SAC: the paper (figure 7c) lists no SQIL values of its own;
    Reddy et al. balance every batch between demonstrations and the agent's replay."""

    PREFIX: ClassVar[str] = "sqil."

    demo_fraction: float = declare(Hyperparameter(0.5, float, low=0, high=1, low_open=True, high_open=True,
                                                  help="share of each update batch drawn from the demonstrations"))


SQIL = SQILArgs.table()


def sqil_config(suite: str, size: str = "small", overrides: Optional[Mapping] = None) -> Dict:
    """sac_config plus the SQIL keys (overrides may name either)."""
    return _compose({**SAC, **SAC_TRANSFER, **TRANSFER, **SQIL}, _sac_presets(suite, size), overrides,
                    {"size": size})


def expert_config(overrides: Optional[Mapping] = None) -> Dict:
    return _compose({**SAC, **EXPERT}, [EXPERT_SAC], overrides)


@dataclass(frozen=True)
class PPOArgs(Args):
    """Downstream PPO for discrete actions (appendix D table "ViZDoom PPO"; clip, value and gradient terms
    are the usual PPO values, the paper does not list them)."""

    PREFIX: ClassVar[str] = "ppo."

    lr: float = declare(rate(3e-4))
    epochs: int = declare(count(10))
    buffer_size: int = declare(count(2048, "steps per rollout"))
    batch_size: int = declare(count(256, "minibatch"))
    gae_lambda: float = declare(fraction(0.95))
    entropy_coef: float = declare(weight(4e-3))
    gamma: float = declare(fraction(0.99))
    hidden: int = declare(count(256, "policy and value MLPs: one hidden layer of 256, ReLU"))
    layers: int = declare(count(1))
    clip: float = declare(rate(0.2))
    value_coef: float = declare(weight(0.5))
    max_grad_norm: float = declare(rate(0.5))
    normalize_advantage: bool = declare(flag(True))
    encoder_lr: float = declare(rate(3e-4, "used when the encoder is trained (finetune, scratch)"))
    deterministic_eval: bool = declare(flag(False, "evaluate by sampling (seeded); argmax policies tend to spin "
                                                   "in place"))
    augment: str = declare(choice("shift", RL_AUGMENTS, "an encoder trained by PPO (scratch, --finetune, "
                                                        "policy-transfer) sees randomly shifted frames in its updates "
                                                        "(RAD, DrQ's pad 4 px); none: off. Frozen encoders and the "
                                                        "oracle see none"))


PPO = PPOArgs.table()
PPO_COMMON = defaults(PPO)

# Size presets, as for SAC: the paper's PPO (one 256-wide layer, 80 minibatches per 2048 steps)
# already fits 2 CPU cores, so "small" keeps it.
PPO_SIZE = {
    "paper": {},
    "small": {},
}


def ppo_config(suite: str, size: str = "small", overrides: Optional[Mapping] = None) -> Dict:
    if size not in PPO_SIZE:
        raise unknown("size preset", size, sorted(PPO_SIZE))
    return _compose({**PPO, **TRANSFER}, [PPO_SIZE[size]], overrides, {"size": size})
