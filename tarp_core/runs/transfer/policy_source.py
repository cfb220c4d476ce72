"""Where a policy-transfer starts: the policy-bc pretrain run a `--encoder policy-transfer[:<run id>]` means.

The policy-transfer baseline is a BC policy pretrained on all pretraining tasks, finetuned by SAC (or, on
suites with discrete actions, by PPO).

`--encoder policy-transfer` uses the latest completed `policy-bc` pretrain run of the
suite whose policy head fits the downstream actor (`sac.hidden` and `sac.layers`, or `ppo.hidden` and
`ppo.layers`); tarp_core.runs.transfer pretrains one on the suite's default datasets when the store
holds none;
`--encoder policy-transfer:<run id>` names the run. The learner then starts from the whole
pretrained policy: the encoder (trained further by the learner's loss, as with --finetune)
and the actor's weights; only SAC's critics, or PPO's value head, start from scratch.
"""

from typing import Dict, Optional, Tuple

from tarp_core.encoder_sources import POLICY_TRANSFER as NAME, named_policy_run
from tarp_core.errors import BadInput

POLICY_METHOD = "policy-bc"


def actor_shape(config: Dict) -> Tuple[str, int, int]:
    """(learner prefix, hidden units, hidden layers) of the downstream actor a learner `config` builds."""
    prefix = "ppo." if "ppo.hidden" in config else "sac."
    return prefix, int(config[f"{prefix}hidden"]), int(config[f"{prefix}layers"])


def _head_fits(policy_config: Dict, config: Dict) -> bool:
    _, hidden, layers = actor_shape(config)
    return (int(policy_config.get("policy.hidden", -1)) == hidden
            and int(policy_config.get("policy.layers", -1)) == layers)


def _explicit_run(source: str) -> Optional[int]:
    text = named_policy_run(source)
    if not text:
        return None
    if not text.isdigit():
        raise BadInput(f"--encoder {source}: expected {NAME}:<run id of a {POLICY_METHOD} pretrain run>")
    return int(text)


def policy_run(source: str, suite: str, config: Dict, store) -> Optional[int]:
    """The id of the policy-bc pretrain run that `source` means: the one it names, else the store's newest
    completed one whose policy fits this learner's actor, else None (tarp_core.runs.transfer pretrains one)."""
    explicit = _explicit_run(source)
    if explicit is not None:
        run = store.get_run(explicit)
        if run.kind != "pretrain" or run.method != POLICY_METHOD:
            raise BadInput(f"run {explicit} is a {run.kind} run of {run.method}, not a {POLICY_METHOD} pretrain run; "
                           f"pretrain one with `tarp pretrain --method {POLICY_METHOD} --env {suite}`")
        if run.status != "completed":
            raise BadInput(f"{POLICY_METHOD} run {explicit} is {run.status}, not completed")
        if not _head_fits(run.config, config):
            prefix, hidden, layers = actor_shape(config)
            raise BadInput(f"the policy of run {explicit} has {run.config.get('policy.layers')} hidden layers of "
                           f"{run.config.get('policy.hidden')} units, but this {prefix.rstrip('.').upper()} actor has "
                           f"{layers} of {hidden}; pretrain it with --set policy.hidden={hidden} "
                           f"--set policy.layers={layers}")
        return explicit
    for run in reversed(store.list_runs(kind="pretrain", method=POLICY_METHOD, suite=suite, status="completed")):
        if _head_fits(run.config, config):
            return run.id
    return None


def no_policy(suite: str, config: Dict) -> BadInput:
    """The error of a policy-transfer whose store holds no policy-bc run that fits the learner's actor."""
    prefix, hidden, layers = actor_shape(config)
    return BadInput(f"no completed {POLICY_METHOD} run in the store fits this {prefix.rstrip('.').upper()} actor; "
                    f"pretrain one with `tarp pretrain --method {POLICY_METHOD} --env {suite} --set policy.hidden={hidden} "
                    f"--set policy.layers={layers}`")


def policy_overrides(config: Dict) -> Dict:
    """The policy-bc hyperparameters that make its policy fit the actor of the learner `config`."""
    _, hidden, layers = actor_shape(config)
    return {"policy.hidden": hidden, "policy.layers": layers}


def load_policy(run_id: int, store, expect: Dict, suite: str) -> Tuple[object, Dict, Dict]:
    """(encoder, checkpoint, actor state dict) of a policy-bc run."""
    from tarp_core.encoders import load_encoder

    encoder, ckpt = load_encoder(run_id, store=store, expect=expect, env=suite)
    if "policy" not in ckpt:
        raise BadInput(f"the checkpoint of run {run_id} holds no policy (method {ckpt.get('method')})")
    return encoder, ckpt, ckpt["policy"]["actor"]
