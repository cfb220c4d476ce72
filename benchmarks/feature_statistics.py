"""What the standardised features protocol costs when a transfer starts (issue 33): drawing its sample of
10,000 frame stacks from pretraining-sized datasets and encoding them, one torch thread.

    python benchmarks/feature_statistics.py [--episodes 30] [--steps 500]

Writes three synthetic 64x64 datasets (stand, walk, walk_back; --episodes of --steps steps each, tarp's
HDF5 layout and LZF) to a temporary folder, then times tarp_core.data.frame_sample.sample_stacks and the
encoder pass of tarp_core.runs.transfer.features over them.
"""

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the tests' square-episode writer


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument("--steps", type=int, default=500)
    args = parser.parse_args()
    torch.set_num_threads(1)
    from test_offline_data import write_squares

    from tarp_core.data.frame_sample import sample_stacks
    from tarp_core.nets import ConvEncoder
    from tarp_core.nets.standardised import FeatureStatistics
    from tarp_core.runs.transfer.features import ENCODE_BATCH, SAMPLE_FRAMES, SAMPLE_SEED

    root = Path(tempfile.mkdtemp(prefix="tarp-featstats-"))
    files = [write_squares(root / f"{task}.h5", task, episodes=args.episodes, steps=args.steps, seed=i)
             for i, task in enumerate(("stand", "walk", "walk_back"))]
    start = time.perf_counter()
    stacks = sample_stacks(files, 3, SAMPLE_FRAMES, SAMPLE_SEED)
    sampled = time.perf_counter() - start
    encoder = ConvEncoder().eval()
    start = time.perf_counter()
    with torch.no_grad():
        features = torch.cat([encoder(torch.from_numpy(stacks[i:i + ENCODE_BATCH]))
                              for i in range(0, len(stacks), ENCODE_BATCH)])
    FeatureStatistics.of(features)
    encoded = time.perf_counter() - start
    print(json.dumps({"episodes": 3 * args.episodes, "frames_per_episode": args.steps + 1, "stacks": len(stacks),
                      "sample_s": round(sampled, 2), "encode_s": round(encoded, 2)}))


if __name__ == "__main__":
    main()
