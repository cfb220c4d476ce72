"""SAC update throughput at the paper's network sizes (appendix D: 1024-wide MLPs, batch 256).

Prints, measured in this one run:
  * updates/s with feature replay (the frozen encoder's 256-d features stored once per env step),
  * its ratio to the same SAC replaying uint8 images through the frozen encoder (target >= 1.8x),
  * the matmul FLOP rate of the feature-replay updates as a fraction of a plain large matmul's
    FLOP rate (target >= 0.6), for one member and for a batch of `--members` (one member per seed,
    as `tarp transfer --seeds` trains them; target 0.8 at 5).
Usage: python benchmarks/transfer_speed.py [--seconds 30] [--rounds 5] [--threads 2] [--members 5] [--size paper]
"""

import argparse
import json
import time

import numpy as np
import torch

from tarp_core.config import sac_config
from tarp_core.nets import ConvEncoder
from tarp_core.rl.replay import FeatureReplay, FrameReplay
from tarp_core.rl.sac import SAC

ACTION_DIM, LATENT, FILL = 6, 256, 20000


def timed(fn, seconds: float) -> float:
    """Calls per second of fn over about `seconds` (after a short warm-up)."""
    for _ in range(3):
        fn()
    calls, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        fn()
        calls += 1
    return calls / (time.perf_counter() - start)


def synthetic_replays(fill: int, rng: np.random.Generator):
    """A feature replay and an image replay of `fill` random transitions (walker sizes)."""
    features = FeatureReplay(fill, 1, LATENT, ACTION_DIM)
    frames = FrameReplay(fill, (3, 64, 64), 3, ACTION_DIM)
    frames.start_episode(rng.integers(0, 256, (3, 64, 64), dtype=np.uint8))
    for i in range(fill - 1):
        action = rng.uniform(-1, 1, ACTION_DIM).astype(np.float32)
        features.add(rng.standard_normal((1, LATENT)), action[None], rng.standard_normal(1), np.zeros(1),
                     rng.standard_normal((1, LATENT)))
        frames.add(action, float(rng.standard_normal()), False, rng.integers(0, 256, (3, 64, 64), dtype=np.uint8))
    return features, frames


def matmul_flop_rate(seconds: float, n: int = 2048) -> float:
    a, b = torch.randn(n, n), torch.randn(n, n)
    return timed(lambda: torch.mm(a, b), seconds) * 2 * n ** 3


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=30.0, help="Total measuring time per configuration.")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=5, help="Alternating measurement rounds.")
    parser.add_argument("--members", type=int, default=5, help="Members of the batched measurement.")
    parser.add_argument("--size", default="paper", choices=("paper", "small"),
                        help="Network preset (paper: 1024x2; small: 256x2), batch 256 either way.")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    config = sac_config("dmc", size=args.size, overrides={"sac.batch_size": 256})
    batch = int(config["sac.batch_size"])

    features, frames = synthetic_replays(FILL, rng)

    encoder = ConvEncoder().requires_grad_(False).eval()
    gamma = float(config["sac.gamma"])

    sac_features = SAC(LATENT, ACTION_DIM, config)
    def feature_update():
        o, a, r, nd, o2 = features.sample(batch, rng)
        sac_features.update(o, a, r, gamma * nd, o2)

    sac_images = SAC(LATENT, ACTION_DIM, config)
    def image_update():
        o, a, r, nd, o2 = frames.sample(batch, rng)
        with torch.no_grad():
            f, f2 = encoder(o[0]).unsqueeze(0), encoder(o2[0]).unsqueeze(0)
        sac_images.update(f, a, r, gamma * nd, f2)

    members = args.members
    batched = FeatureReplay(FILL // members, members, LATENT, ACTION_DIM)
    for i in range(FILL // members):
        batched.add(rng.standard_normal((members, LATENT)), rng.uniform(-1, 1, (members, ACTION_DIM)),
                    rng.standard_normal(members), np.zeros(members), rng.standard_normal((members, LATENT)))
    sac_batched = SAC(LATENT, ACTION_DIM, config, members=members, member_seeds=list(range(members)))

    def batched_update():
        o, a, r, nd, o2 = batched.sample(batch, rng)
        sac_batched.update(o, a, r, gamma * nd, o2)

    # Alternate the measurements over several rounds and take medians, so that load from
    # other processes affects all of them alike.
    peaks, feature_rates, image_rates, batched_rates = [], [], [], []
    for _ in range(args.rounds):
        peaks.append(matmul_flop_rate(args.seconds / args.rounds / 2))
        feature_rates.append(timed(feature_update, args.seconds / args.rounds))
        image_rates.append(timed(image_update, args.seconds / args.rounds))
        batched_rates.append(timed(batched_update, args.seconds / args.rounds))
    peak, feature_rate, image_rate, batched_rate = (float(np.median(x)) for x in
                                                    (peaks, feature_rates, image_rates, batched_rates))
    batched_efficiency = batched_rate * sac_batched.update_matmul_flops(batch) / peak
    flops = sac_features.update_matmul_flops(batch)
    efficiency = feature_rate * flops / peak
    result = {
        "hidden": int(config["sac.hidden"]), "batch": batch, "threads": args.threads,
        "feature_replay_updates_per_s": round(feature_rate, 2),
        "image_replay_updates_per_s": round(image_rate, 2),
        "feature_vs_image_ratio": round(feature_rate / image_rate, 2),
        "update_gflop": round(flops / 1e9, 3),
        "update_gflop_per_s": round(feature_rate * flops / 1e9, 1),
        "matmul_gflop_per_s": round(peak / 1e9, 1),
        "flop_rate_fraction": round(efficiency, 3),
        "members": members,
        "batched_member_updates_per_s": round(batched_rate * members, 2),
        "batched_flop_rate_fraction": round(batched_efficiency, 3),
    }
    print(f"SAC at {args.size} sizes (hidden {result['hidden']}, batch {batch}, {args.threads} threads)")
    print(f"  feature replay      {feature_rate:8.2f} updates/s")
    print(f"  image replay        {image_rate:8.2f} updates/s (frozen encoder on every sampled batch)")
    print(f"  ratio               {feature_rate / image_rate:8.2f}x   (target >= 1.8x)")
    print(f"  update FLOP rate    {feature_rate * flops / 1e9:8.1f} GFLOP/s ({flops / 1e9:.2f} GFLOP per update)")
    print(f"  large matmul        {peak / 1e9:8.1f} GFLOP/s")
    print(f"  fraction            {efficiency:8.3f}    (target >= 0.6)")
    print(f"  {members} members          {batched_rate * members:8.2f} member-updates/s, fraction "
          f"{batched_efficiency:.3f} (target 0.8)")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
