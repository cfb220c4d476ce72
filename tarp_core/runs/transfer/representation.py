"""What a transfer's agent sees, resolved for the learner: the Representation (tarp_core.rl.offpolicy)
of a source (`scratch`, `oracle`, `policy-transfer[:<run id>]`, a pretrain run id, an encoder
checkpoint file, or an encoder from outside tarp: a TorchScript file or a plug-in,
tarp_core.external_encoders) with the env options it is seen through (the suite's image size, frame stack and
action repeat, and the config's `env.*` keys). The run layer reads the env registry here so that the
learners never do.
"""

from typing import Dict, Optional

import numpy as np

from tarp_core.errors import BadInput


def requested_env_options(config: Optional[Dict]) -> Dict[str, int]:
    """The observation settings a transfer's config asks for (`--set env.image_size=N`, ...; the keys of
    tarp_core.envs.ENV_OPTIONS), as make's options; the rest follow the encoder or the suite."""
    from tarp_core.envs import env_options

    return env_options({k: v for k, v in (config or {}).items() if k.startswith("env.")})[0]


def resolve_representation(source: str, suite: str, finetune: bool, store=None, config: Optional[Dict] = None):
    """`scratch`, `oracle`, `policy-transfer[:<run id>]`, a pretrain run id, an encoder checkpoint path,
    or an external encoder (`file:PATH` or a TorchScript file, `plugin:NAME`).

    policy-transfer needs the learner `config` (its actor must fit the pretrained policy) and the
    store; while the store holds no policy that fits, its representation has no encoder yet (a check,
    not a result: tarp_core.runs.transfer pretrains the policy first).

    The env the agent sees (`env_options`) is the suite's, with the config's `env.*` keys
    (`--set env.image_size=32`, as the data was collected); an encoder is checked against it.
    """
    from tarp_core.encoder_sources import is_policy_transfer
    from tarp_core.encoders import load_encoder
    from tarp_core.envs import get_suite
    from tarp_core.external_encoders import is_external
    from tarp_core.nets import ConvEncoder
    from tarp_core.runs.transfer import policy_source
    from tarp_core.rl.representation import Representation

    s = get_suite(suite)
    asked = requested_env_options(config)
    options = {"image_size": s.image_size, "frame_stack": s.frame_stack, "action_repeat": s.action_repeat, **asked}
    expect = {"image_size": options["image_size"], "channels": s.channels, "frame_stack": options["frame_stack"]}
    if is_policy_transfer(source):
        if store is None or config is None:
            raise BadInput("policy-transfer needs the experiment store and the learner config")
        run_id = policy_source.policy_run(source, suite, config, store)
        if run_id is None:
            return Representation("trained", policy_source.NAME, env_options=options)
        encoder, ckpt, actor = policy_source.load_policy(run_id, store, expect, suite)
        return Representation("trained", policy_source.NAME, encoder, parent_run=run_id, checkpoint=ckpt,
                              actor=actor, env_options=options)
    if source == "oracle":
        if finetune:
            raise BadInput("--finetune needs an encoder; the oracle baseline learns from the true state")
        scaled = (config or {}).get("state") == "scaled" and s.state_scale is not None
        return Representation("oracle", "oracle", env_options=options,
                              state_scale=np.asarray(s.state_scale, np.float32) if scaled else None)
    if source == "scratch":
        encoder = ConvEncoder(image_size=options["image_size"], in_channels=s.channels * options["frame_stack"],
                              frame_stack=options["frame_stack"])
        return Representation("trained", "scratch", encoder, scratch=True, env_options=options)
    if is_external(source):
        return _external(source, finetune, expect, suite, config, options)
    try:
        encoder, ckpt = load_encoder(source, store=store, expect=expect, env=suite)
    except BadInput as err:
        raise BadInput(f"{err}{_env_settings_hint(source, store, s.channels)}") from None
    parent = ckpt.get("run_id")
    if parent is not None and store is not None and not store.list_runs(ids=[parent]):
        parent = None  # a checkpoint file from another store: its run id means nothing here
    return Representation("trained" if finetune else "frozen", ckpt.get("method") or "pretrained", encoder,
                          parent_run=parent, checkpoint=ckpt, env_options=options)


def _external(source: str, finetune: bool, expect: Dict, suite: str, config: Optional[Dict], options: Dict):
    """An external encoder, checked against the env; a run that recorded the file's checksum (one
    resuming) refuses a file that has changed since."""
    from tarp_core.encoders import check_spec
    from tarp_core.external_encoders import identity, label, load_external
    from tarp_core.rl.representation import Representation

    recorded = {k: v for k, v in (config or {}).items() if k in ("encoder.sha256", "encoder.version")}
    now = identity(source)
    changed = [k for k, v in recorded.items() if now.get(k) != v]
    if changed:
        raise BadInput(f"encoder {source} has changed since this run started ({changed[0]} {now.get(changed[0])}, "
                       f"recorded {recorded[changed[0]]}); restore the file, or start a new run")
    encoder = load_external(source)
    check_spec(encoder.spec, expect, label(source), suite)
    return Representation("trained" if finetune else "frozen", label(source), encoder,
                          checkpoint={"spec": encoder.spec, "method": label(source), **now}, env_options=options)


def _env_settings_hint(source, store, channels: int) -> str:
    """How to ask for the env an encoder of the suite's channels was trained on (its data was collected
    with `--set env.*`); empty when the channels differ too (another suite's encoder)."""
    from tarp_core.encoders import load_checkpoint

    spec = load_checkpoint(source, store)[0]["spec"]
    if spec.get("channels") != channels:
        return ""
    return (f"; to transfer to an env like its data, pass --set env.image_size={spec['image_size']} "
            f"--set env.frame_stack={spec['frame_stack']}")
