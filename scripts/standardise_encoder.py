"""An encoder whose features come out standardised: each dimension's mean and std over frames of its
pretraining data folded into its last linear layer, so the file is the same architecture and any
`tarp transfer --encoder <file>` takes it. It tests whether a frozen encoder transfers badly because of
its features' scale (scripts/feature_scale.py) rather than what they hold.

    MUJOCO_GL=egl python scripts/standardise_encoder.py --db sqlite:///study/runs.db --encoder 64 \\
        --out std/tarp-cql-std.pt
    tarp --db sqlite:///std/runs.db transfer --env dmc --task run --encoder std/tarp-cql-std.pt --seeds 0 \\
        --steps 100000 --size small --distractors images --set eval_every=10000 --set eval_episodes=10

The method it records is the encoder's with "+std" (tarp-cql+std), so reports keep it apart.
"""

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

import torch  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--db", required=True, help="the store that holds the encoder's pretrain run")
    parser.add_argument("--encoder", required=True, help="a pretrain run id or encoder checkpoint")
    parser.add_argument("--out", required=True, help="the standardised encoder's file")
    parser.add_argument("--data", nargs="+", help="frames to standardise on (default: its pretraining datasets)")
    parser.add_argument("--every", type=int, default=5, help="use every n-th episode (default 5)")
    args = parser.parse_args()

    from tarp_core.analysis.inputs import encode_frames, episode_frames, load_analysis_input
    from tarp_core.encoders import save_encoder
    from tarp_core.store import Store

    torch.set_num_threads(1)
    loaded = load_analysis_input(Store(args.db), args.encoder, args.data)
    frame, first = episode_frames(loaded.data, range(0, len(loaded.data.episode_frames), args.every))
    features = encode_frames(loaded.encoder, loaded.data, frame, first)
    spread = features.std(0)
    mean, std = features.mean(0), spread.clamp_min(1e-6)
    encoder = loaded.encoder
    with torch.no_grad():  # (W x + b - mean) / std = (W / std) x + (b - mean) / std
        encoder.linear.weight.div_(std[:, None])
        encoder.linear.bias.sub_(mean).div_(std)
    save_encoder(args.out, encoder, f"{loaded.method}+std")
    print(f"{args.out}: {loaded.method} standardised on {len(frame)} frames of {len(loaded.files)} files "
          f"(feature std before: median {spread.median():.3f})")


if __name__ == "__main__":
    main()
