"""What tarp's downstream SAC preset saves against the paper's, per env step of a transfer (issue 33).

The paper (appendix D) updates SAC once per agent step at batch 256 with 1024-wide 2-layer MLPs; tarp's
`--size small` updates once every two agent steps at batch 128 with 256-wide ones. Measured here, in
one run with the presets alternating over `--rounds` (medians), for a frozen encoder (replayed 256-d
features) and for scratch (the encoder trained on every update, uint8 stacks replayed): the learner's
seconds per 1,000 env steps (action repeat 2), each deviation alone and together.

    python benchmarks/sac_presets.py [--seconds 8] [--rounds 3] [--threads 1]

The update only: env stepping and rendering (about 4.5 ms per agent step here) come on top of it.
"""

import argparse
import json

import numpy as np
import torch

from tarp_core.config import sac_config
from tarp_core.nets import ConvEncoder
from tarp_core.rl.sac import SAC
from transfer_speed import ACTION_DIM, LATENT, synthetic_replays, timed  # run from benchmarks/ (sys.path[0])

FILL, ACTION_REPEAT = 5000, 2
# (name, hidden, batch, agent steps per update)
PRESETS = (("paper: 1024x2, batch 256, every step", 1024, 256, 1),
           ("1024x2, batch 256, every 2 steps", 1024, 256, 2),
           ("256x2, batch 256, every step", 256, 256, 1),
           ("256x2, batch 128, every step", 256, 128, 1),
           ("small: 256x2, batch 128, every 2 steps", 256, 128, 2))


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=8.0, help="Measuring time per preset and round.")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    features, frames = synthetic_replays(FILL, rng)

    updates = {}
    for name, hidden, batch, _ in PRESETS:
        config = sac_config("dmc", "paper", {"sac.hidden": hidden, "sac.batch_size": batch})
        frozen = SAC(LATENT, ACTION_DIM, config)
        scratch = SAC(LATENT, ACTION_DIM, config, encoder=ConvEncoder(), train_encoder=True)

        def frozen_update(sac=frozen, batch=batch):
            o, a, r, nd, o2 = features.sample(batch, rng)
            sac.update(o, a, r, 0.99 * nd, o2)

        def scratch_update(sac=scratch, batch=batch):
            o, a, r, nd, o2 = frames.sample(batch, rng)
            sac.update(o, a, r, 0.99 * nd, o2)

        updates[name] = {"frozen": frozen_update, "scratch": scratch_update}
    rates = {(name, kind): [] for name in updates for kind in ("frozen", "scratch")}
    for _ in range(args.rounds):
        for name in updates:
            for kind, fn in updates[name].items():
                rates[(name, kind)].append(timed(fn, args.seconds))
    rows = []
    for name, hidden, batch, every in PRESETS:
        row = {"preset": name, "hidden": hidden, "batch": batch, "agent_steps_per_update": every}
        for kind in ("frozen", "scratch"):
            per_s = float(np.median(rates[(name, kind)]))
            row[f"{kind}_updates_per_s"] = round(per_s, 2)
            row[f"{kind}_s_per_1000_env_steps"] = round(1000 / ACTION_REPEAT / every / per_s, 1)
        rows.append(row)
    paper = rows[0]
    for row in rows:
        for kind in ("frozen", "scratch"):
            row[f"{kind}_saving"] = round(paper[f"{kind}_s_per_1000_env_steps"] / row[f"{kind}_s_per_1000_env_steps"], 2)
    print(f"| preset | frozen: updates/s | s / 1,000 env steps | saving | scratch: updates/s | s / 1,000 env steps | saving |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for row in rows:
        print(f"| {row['preset']} | {row['frozen_updates_per_s']} | {row['frozen_s_per_1000_env_steps']} | "
              f"{row['frozen_saving']}x | {row['scratch_updates_per_s']} | {row['scratch_s_per_1000_env_steps']} | "
              f"{row['scratch_saving']}x |")
    print(json.dumps({"threads": args.threads, "rows": rows}))


if __name__ == "__main__":
    main()
