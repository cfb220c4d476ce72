"""Frames of the walker and Meta-World at each Distracting Control difficulty, as one PNG grid.

One row per (suite, difficulty): difficulty 0 (`images`, the video alone), `images@easy`, `@medium`
and `@hard`. The first four columns are agent steps 0, 15, 30 and 45 of one episode (the expert
acting; the camera moves smoothly), the last two the first frames of the next two episodes (a new
video, camera pose and colour shift each episode). Frames are the 64x64 observations, enlarged 2x.

    MUJOCO_GL=egl python scripts/distractor_difficulty_grid.py [--out docs/img/distractor-difficulty.png]
"""

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

import numpy as np  # noqa: E402
from PIL import Image, ImageDraw  # noqa: E402

LEVELS = ("images", "images@easy", "images@medium", "images@hard")
SCENES = (("dmc", "walk"), ("metaworld", "push"))
STEPS = (0, 15, 30, 45)
SEED = 7
SCALE = 2
LABEL_WIDTH = 150


def episode_frames(suite_name: str, task: str, spec: str) -> list:
    from tarp_core.envs import make
    from tarp_core.policies import get_expert

    env = make(suite_name, task, seed=SEED, distractors=spec)
    policy = get_expert(suite_name, task)
    frames = []
    obs, info = env.reset(seed=SEED)
    policy.reset(SEED)
    for t in range(max(STEPS) + 1):
        if t in STEPS:
            frames.append(obs[-3:].transpose(1, 2, 0))
        obs, _, _, _, info = env.step(policy.act(obs, info))
    for _ in range(2):
        obs, _ = env.reset()
        frames.append(obs[-3:].transpose(1, 2, 0))
    env.close()
    return frames


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/img/distractor-difficulty.png"))
    args = parser.parse_args(argv)
    rows, labels = [], []
    for suite, task in SCENES:
        for spec in LEVELS:
            rows.append(np.concatenate(episode_frames(suite, task, spec), axis=1))
            labels.append(f"{suite} {task}\n{spec if '@' in spec else 'images (0)'}")
    grid = np.concatenate(rows, axis=0)
    size = grid.shape[0] // len(rows) * SCALE
    image = Image.fromarray(grid).resize((grid.shape[1] * SCALE, grid.shape[0] * SCALE), Image.Resampling.NEAREST)
    canvas = Image.new("RGB", (image.width + LABEL_WIDTH, image.height), "white")
    canvas.paste(image, (LABEL_WIDTH, 0))
    draw = ImageDraw.Draw(canvas)
    for i, label in enumerate(labels):
        draw.multiline_text((8, i * size + size // 2 - 12), label, fill="black")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    canvas.save(args.out, optimize=True)
    print(f"wrote {args.out} ({canvas.width}x{canvas.height})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
