"""tarp's frozen-encoder SAC against stable-baselines3's SAC with the same frozen encoder, in one run.

Both learn distracting walker-run from 64x64 frames through the same frozen ConvEncoder, with the
same sizes (2x256 MLPs, batch 256), 1,000 random agent steps, then one update per agent step for
`--updates` steps, on one torch thread. stable-baselines3 (`pip install stable-baselines3`, a
benchmark-only dependency) stores images and re-encodes every sampled batch; tarp encodes each
observation once and replays features. Also measured: tarp with 5 seeds in one process (what the
seed batch adds). Prints agent steps/s and the ratios as JSON.
Usage: python benchmarks/vs_sb3.py [--updates 500] [--rounds 2]
"""

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import torch  # noqa: E402

WARMUP = 1000  # agent steps of random actions


def tarp_rate(encoder_file, seeds, updates, root) -> float:
    from tarp_core.config import sac_config
    from tarp_core.runs.transfer.learners import train_seeds
    from tarp_core.store import Store

    repeat = 2
    agent_steps = WARMUP + updates
    config = sac_config("dmc", "small", {
        "steps": agent_steps * repeat, "sac.initial_steps": WARMUP * repeat, "sac.batch_size": 256,
        "sac.update_every": 1, "eval_every": 100 * agent_steps * repeat, "eval_episodes": 1, "eval_episode_steps": 1})
    store = Store(f"sqlite:///{root}/tarp-{len(seeds)}-{time.time_ns()}.db")
    start = time.perf_counter()
    train_seeds("dmc", "run", str(encoder_file), config, seeds, distractors="images", store=store,
                checkpoint_root=Path(root) / "ckpt", device="cpu")
    return agent_steps * len(seeds) / (time.perf_counter() - start)


def sb3_rate(encoder_file, updates) -> float:
    import gymnasium as gym
    from stable_baselines3 import SAC
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

    from tarp_core.encoders import load_encoder
    from tarp_core.envs.members import make_transfer_env

    class FrozenEncoder(BaseFeaturesExtractor):
        def __init__(self, observation_space: gym.spaces.Box):
            encoder, _ = load_encoder(str(encoder_file))
            super().__init__(observation_space, encoder.latent)
            self.encoder = encoder.requires_grad_(False).eval()

        def forward(self, obs):
            with torch.no_grad():
                return self.encoder(obs)

    start = time.perf_counter()
    env = make_transfer_env("dmc", "run", 0, "images", "pixels")
    model = SAC("CnnPolicy", env, batch_size=256, learning_starts=WARMUP, train_freq=1, gradient_steps=1,
                buffer_size=WARMUP + updates, seed=0, device="cpu", verbose=0,
                policy_kwargs={"features_extractor_class": FrozenEncoder, "net_arch": [256, 256],
                               "normalize_images": False})
    model.learn(total_timesteps=WARMUP + updates)
    return (WARMUP + updates) / (time.perf_counter() - start)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--updates", type=int, default=500)
    parser.add_argument("--rounds", type=int, default=2, help="Alternating rounds; medians are reported.")
    args = parser.parse_args()
    torch.set_num_threads(1)
    from tarp_core.encoders import save_encoder
    from tarp_core.nets import ConvEncoder

    root = tempfile.mkdtemp(prefix="tarp-vs-sb3-")
    torch.manual_seed(0)
    encoder_file = save_encoder(Path(root) / "encoder.pt", ConvEncoder(), method="atc")
    rates = {"tarp_1_seed": [], "sb3_1_seed": [], "tarp_5_seeds": []}
    for _ in range(args.rounds):
        rates["tarp_1_seed"].append(tarp_rate(encoder_file, [0], args.updates, root))
        rates["sb3_1_seed"].append(sb3_rate(encoder_file, args.updates))
        rates["tarp_5_seeds"].append(tarp_rate(encoder_file, [0, 1, 2, 3, 4], args.updates, root))
    median = {k: round(float(np.median(v)), 2) for k, v in rates.items()}
    print(json.dumps({"agent_steps_per_s": median, "warmup_agent_steps": WARMUP, "updates": args.updates,
                      "tarp_vs_sb3": round(median["tarp_1_seed"] / median["sb3_1_seed"], 1),
                      "seed_batch_vs_one_seed": round(median["tarp_5_seeds"] / median["tarp_1_seed"], 2)}))


if __name__ == "__main__":
    main()
