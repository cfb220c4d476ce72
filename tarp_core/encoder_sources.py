"""What a transfer starts from, named by one string, and what follows from the name: the one parser of it.

    oracle                   the true low-dimensional state, no encoder
    scratch                  the paper's encoder drawn at random and trained by RL
    policy-transfer[:<id>]   a behaviour-cloned policy (encoder and actor) finetuned by SAC
    <run id>, <path>         a pretrained encoder (a pretrain run of the store, a checkpoint file)
    file:PATH, plugin:NAME   an encoder from outside tarp (tarp_core.external_encoders)

Recipes name their encoders the same way, with a method's name standing for its pretraining. Whether the
encoder is trained by RL, kept frozen, or recorded as finetuned is decided here (`trains_encoder`,
`is_frozen`, `finetunes`), for the run layer, the recipes and the runner alike. Imports nothing.
"""

from typing import Optional

ORACLE, SCRATCH, POLICY_TRANSFER = "oracle", "scratch", "policy-transfer"
BASELINES = (SCRATCH, ORACLE, POLICY_TRANSFER)
_POLICY_PREFIX = POLICY_TRANSFER + ":"


def is_policy_transfer(source) -> bool:
    source = str(source)
    return source == POLICY_TRANSFER or source.startswith(_POLICY_PREFIX)


def named_policy_run(source) -> Optional[str]:
    """What `policy-transfer:<text>` names after the colon ("" or None when it names none)."""
    source = str(source)
    return source[len(_POLICY_PREFIX):] if source.startswith(_POLICY_PREFIX) else None


def policy_transfer_of(run_id: int) -> str:
    """The source naming the policy of pretrain run `run_id`."""
    return f"{_POLICY_PREFIX}{int(run_id)}"


def trains_encoder(source, finetune: bool) -> bool:
    """Whether RL trains an encoder: scratch, policy-transfer, or a pretrained encoder finetuned."""
    source = str(source)
    return source == SCRATCH or is_policy_transfer(source) or (bool(finetune) and source != ORACLE)


def is_frozen(source, finetune: bool) -> bool:
    """Whether the transfer keeps a pretrained encoder frozen (the transfers with a features protocol)."""
    return str(source) != ORACLE and not trains_encoder(source, finetune)


def finetunes(source, finetune: bool) -> bool:
    """The run's recorded `finetune`: a pretrained encoder trained further by RL (asked for, or policy-transfer's
    pretrained policy); scratch trains one from random weights and is not finetuned."""
    return bool(finetune) or is_policy_transfer(source)
