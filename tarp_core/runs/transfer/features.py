"""How a transfer's frozen features reach its learner: the protocol and, for `standardised`, its statistics.

`standardised` (the default for every frozen encoder) shifts and scales each feature dimension by its
mean and standard deviation (tarp_core.nets.standardised) over a fixed, seeded sample of the encoder's own
pretraining frames, never a target task's; `raw` hands the learner the features as the encoder gives
them (the paper's code). Encoders trained by RL (scratch, --finetune, policy-transfer) and the oracle have
no protocol. What a frozen transfer records (and its key holds):

    features          standardised | raw
    features.frames   stacks in the sample (SAMPLE_FRAMES)        | standardised only
    features.seed     the sample's seed (SAMPLE_SEED)              |
    features.floor    the std floor, a share of the median std     |
    features.data     the files of --features-data, when given: they enter the key as data (their
                      identities), else the encoder's pretraining datasets stand, through its key

The statistics are computed when the transfer starts (and again when it resumes: the same sample gives
the same numbers), from the encoder as it is loaded.
"""

import dataclasses
from pathlib import Path
from typing import Dict, List, Optional, Sequence

from tarp_core.errors import BadInput, unknown
from tarp_core.progress import ProgressFn, no_progress

PROTOCOLS = ("standardised", "raw")
DEFAULT = "standardised"
SAMPLE_FRAMES = 10_000
SAMPLE_SEED = 0
ENCODE_BATCH = 256
WAYS_OUT = "name its pretraining frames with --features-data PATH, or take the features as they are with --features raw"


def features_config(protocol: Optional[str], data: Sequence[str], frozen: bool) -> Dict:
    """The config entries of the protocol (see the module docstring); `protocol` None: the default.
    `data`: the files or folders of --features-data (recorded as absolute paths of files)."""
    from tarp_core.nets.standardised import FLOOR

    if protocol is not None and protocol not in PROTOCOLS:
        raise unknown("--features", protocol, PROTOCOLS)
    if not frozen:
        if protocol is not None or data:
            raise BadInput("--features and --features-data are for frozen encoders; scratch, --finetune, "
                           "policy-transfer and oracle transfers have no frozen features")
        return {}
    protocol = protocol or DEFAULT
    if protocol == "raw":
        if data:
            raise BadInput("--features-data gives the frames of --features standardised; --features raw uses none")
        return {"features": "raw"}
    out = {"features": protocol, "features.frames": SAMPLE_FRAMES, "features.seed": SAMPLE_SEED,
           "features.floor": FLOOR}
    if data:
        from tarp_core.data.offline import find_datasets

        out["features.data"] = [str(Path(f).resolve()) for f in find_datasets(data)]  # folders expanded
    return out


def check_data(paths: Sequence[str], suite) -> List[str]:
    """The dataset files of --features-data (folders expanded), refused in one line when one is not a tarp
    dataset or holds a target task of `suite` (a tarp_core.envs suite)."""
    from tarp_core.data.offline import dataset_attrs, find_datasets

    files = find_datasets(paths)
    if not files:
        raise BadInput("--features-data names no dataset files")
    for path, attrs in dataset_attrs(files).items():  # BadInput for a file that is not a tarp dataset
        if str(attrs.get("task")) in suite.target_tasks:
            raise BadInput(f"--features-data {path} holds data of {attrs['task']}, a target task of {suite.name}: "
                           "feature statistics come from pretraining frames, never a target task's")
    return files


def statistics_files(config: Dict, rep, store, suite) -> List[str]:
    """The files a standardised transfer's sample is drawn from: --features-data's (refused if one holds a
    target task), else the datasets the encoder's pretrain run read: its own frames, whatever they hold
    (pretraining refuses target-task data unless told, and a one-task suite such as gym: has no other)."""
    if config.get("features.data"):
        return check_data(config["features.data"], suite)
    records = store.run_datasets(rep.parent_run) if rep.parent_run is not None else []
    if not records:
        raise BadInput(f"the {rep.label} encoder has no pretraining data in this store to standardise its features "
                       f"on: {WAYS_OUT}")
    missing = [r.path for r in records if not Path(r.path).is_file()]
    if missing:
        raise BadInput(f"the pretraining datasets of encoder run {rep.parent_run} are gone ({', '.join(missing)}): "
                       f"{WAYS_OUT}")
    return [r.path for r in records]


def standardise(rep, config: Dict, store, suite, progress: ProgressFn = no_progress):
    """`rep` (tarp_core.rl.representation.Representation) with its frozen encoder standardised, when the config's
    protocol says so; else `rep` itself."""
    import torch

    from tarp_core.data.frame_sample import sample_stacks
    from tarp_core.nets.standardised import FeatureStatistics, StandardisedFeatures

    if rep.kind != "frozen" or config.get("features") != "standardised" or isinstance(rep.encoder,
                                                                                      StandardisedFeatures):
        return rep
    encoder = rep.encoder
    stacks = sample_stacks(statistics_files(config, rep, store, suite), int(encoder.frame_stack),
                           int(config["features.frames"]), int(config["features.seed"]))
    expected = (encoder.in_channels, encoder.image_size, encoder.image_size)
    if stacks.shape[1:] != expected:
        raise BadInput(f"the feature statistics' frames are stacks of shape {stacks.shape[1:]}, the {rep.label} "
                       f"encoder takes {expected}")
    encoder.eval()
    features = torch.empty(len(stacks), encoder.latent)
    with torch.no_grad():
        for start in range(0, len(stacks), ENCODE_BATCH):
            stop = min(start + ENCODE_BATCH, len(stacks))
            features[start:stop] = encoder(torch.from_numpy(stacks[start:stop]))
            progress(f"feature statistics {rep.label}", stop, len(stacks))
    try:
        stats = FeatureStatistics.of(features, float(config["features.floor"]))
    except ValueError as err:
        raise BadInput(f"the {rep.label} encoder: {err}; take its features as they are with --features raw") from None
    return dataclasses.replace(rep, encoder=StandardisedFeatures(encoder, stats))
