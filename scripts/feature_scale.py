"""The scale, varying share and directions of frozen encoders' features (tarp_core.analysis.feature_scale),
as a markdown table: for each encoder, every frame of the first `--episodes` episodes of the dataset
files, frame-stacked as in pretraining.

    MUJOCO_GL=egl python scripts/feature_scale.py --db sqlite:///study/runs.db \\
        --data study/datasets/recipes/medium-50ep/dmc/run-expert.h5 --encoders 56,57,55,64,66,scratch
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
    parser.add_argument("--db", required=True, help="the store that holds the pretrain runs")
    parser.add_argument("--data", required=True, nargs="+", help="dataset files (HDF5) to encode")
    parser.add_argument("--encoders", required=True, help="comma-separated pretrain run ids or checkpoint "
                                                           "paths; scratch for a random encoder (seed 0)")
    parser.add_argument("--episodes", type=int, default=10, help="episodes of the data to encode (default 10)")
    args = parser.parse_args()

    from tarp_core.analysis.feature_scale import feature_scale
    from tarp_core.analysis.inputs import encode_frames, episode_frames, load_analysis_input
    from tarp_core.store import Store

    torch.set_num_threads(1)
    store = Store(args.db)
    print("| encoder | method | rms | std (median over dims) | std / rms | directions |")
    print("|---|---|---:|---:|---:|---:|")
    for source in args.encoders.split(","):
        loaded = load_analysis_input(store, source.strip(), args.data, default_frame_stack=3)
        episodes = range(min(args.episodes, len(loaded.data.episode_frames)))
        frame, first = episode_frames(loaded.data, episodes)
        stats = feature_scale(encode_frames(loaded.encoder, loaded.data, frame, first).numpy())
        print(f"| {source.strip()} | {loaded.method} | {stats['rms']:.3f} | {stats['std']:.3f} | "
              f"{stats['std_over_rms']:.3f} | {stats['directions']:.1f} |")


if __name__ == "__main__":
    main()
