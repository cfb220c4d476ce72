"""What resumable checkpoints cost a transfer at the default interval (each evaluation, 10,000 env steps).

For a frozen and a scratch walker-run transfer (small preset, one seed, one thread) it measures, in one run:
  * the training rate (env steps/s) of a short real transfer with checkpoints off,
  * the time to write one seed's checkpoint (its SAC member with optimiser moments, and its replay buffer)
    with the buffer full (sac.buffer_size transitions: the worst case, late in a run),
and prints the share of wall time checkpointing takes at the default interval (target <= 5%).
Usage: python benchmarks/checkpoint_cost.py [--steps 3000]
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


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=3000, help="Env steps of the rate measurement.")
    args = parser.parse_args()
    torch.set_num_threads(1)
    from tarp_core.config import sac_config
    from tarp_core.encoders import atomic_save, save_encoder
    from tarp_core.nets import ConvEncoder
    from tarp_core.rl.replay import FeatureReplay, FrameReplay
    from tarp_core.rl.sac import SAC
    from tarp_core.runs.transfer.learners import train_seeds
    from tarp_core.store import Store

    root = Path(tempfile.mkdtemp(prefix="tarp-ckpt-"))
    torch.manual_seed(0)
    encoder_file = save_encoder(root / "encoder.pt", ConvEncoder(), method="atc")
    interval = int(sac_config("dmc")["eval_every"])
    rng = np.random.default_rng(0)
    for kind in ("frozen", "scratch"):
        config = sac_config("dmc", "small", {"steps": args.steps, "sac.initial_steps": 1000,
                                             "eval_every": 100 * args.steps, "eval_episodes": 1,
                                             "eval_episode_steps": 1, "checkpoint_every": 100 * args.steps})
        store = Store(f"sqlite:///{root}/{kind}.db")
        start = time.perf_counter()
        train_seeds("dmc", "run", str(encoder_file) if kind == "frozen" else "scratch", config, [0],
                    distractors="images", store=store, checkpoint_root=root / "runs")
        rate = args.steps / (time.perf_counter() - start)

        capacity = int(config["sac.buffer_size"])
        if kind == "frozen":
            replay = FeatureReplay(capacity, 1, 256, 6)
            replay.obs.normal_(), replay.next_obs.normal_()
            replay.size = capacity
            sac = SAC(256, 6, config, member_seeds=[0])
        else:
            replay = FrameReplay(capacity, (3, 64, 64), 3, 6)
            replay.frames.copy_(torch.from_numpy(rng.integers(0, 256, replay.frames.shape, dtype=np.uint8)))
            replay.has_next[:] = True
            replay._count = capacity
            encoder = ConvEncoder()
            sac = SAC(256, 6, config, encoder=[encoder], train_encoder=True, member_seeds=[0])
        obs = torch.zeros(1, 8, *((256,) if kind == "frozen" else (9, 64, 64)))
        sac.update(obs, torch.zeros(1, 8, 6), torch.zeros(1, 8), torch.ones(1, 8), obs)  # optimiser moments exist
        start = time.perf_counter()
        atomic_save({"sac": sac.member_state(0), "replay": replay.state_dict()}, root / f"{kind}-resume.pt")
        save = time.perf_counter() - start
        size = (root / f"{kind}-resume.pt").stat().st_size
        between = interval / rate
        print(json.dumps({"encoder": kind, "train_env_steps_per_s": round(rate, 1), "interval_env_steps": interval,
                          "seconds_between_checkpoints": round(between, 1),
                          "checkpoint_write_s": round(save, 2), "checkpoint_mb": round(size / 2 ** 20, 1),
                          "share_of_wall_time": round(save / (between + save), 4)}), flush=True)
        (root / f"{kind}-resume.pt").unlink()


if __name__ == "__main__":
    main()
