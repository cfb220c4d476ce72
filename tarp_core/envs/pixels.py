"""The one pixel pipeline every suite uses: render, resize, distractor, frame stack, observation space.

A suite's env renders its scene, one (h, w, C) or (h, w) uint8 frame per agent step, with the
background painted `KEY_COLOUR` where a distractor video may show; `PixelObservation` does the rest:

    pixels = PixelObservation(render, image_size=64, frame_stack=3, channels=3, distractors="images")
    env.observation_space = pixels.observation_space        # Box(0, 255, (frame_stack*C, H, W), uint8)
    background_id = pixels.reset(rng, seeded=seed is not None)   # picks the episode's video
    obs, frame = pixels.observe(first=True)                 # after the scene's reset
    obs, frame = pixels.observe(first=False)                # after each step: the video's next frame
    return observe(pixels, state, info, first)              # in an env that may also observe "state"

- render: `render()` returns the scene now; a frame that is not image_size x image_size is
  area-averaged to it (`AreaResize`, built once for the scene's frame shape).
- distractor: `make_distractor(distractors, image_size, split)`; `keyed` says whether a video is
  composited (the renderer then paints the key colour), `distractors` is the canonical spec the
  dataset records. `reset` shows a different video each episode (the same one after a seeded reset,
  whatever came before); the t-th observation of an episode shows the video's t-th frame.
- frame stack: uint8, channels first, oldest frame first; the reset fills the stack with its first
  frame. `observe` returns a copy of the stack and the newest frame (C, H, W) (for info["frame"]).

- difficulty: a spec ending in `@easy|medium|hard|<0..1>` also moves the camera and shifts the scene's
  colours (Distracting Control's other two axes). The suite passes `scene(scale, keyed)`, a factory
  of its `SceneDistractions` (scene_distractions.py); a suite without one refuses the difficulty.
  Each reset draws the episode's colours and camera from a generator derived from the env's (one
  draw, after the video's), each step moves the camera, and the suite's render calls
  `pixels.scene.apply(data)` before drawing. Difficulty 0 draws nothing: frames are as without it.

`tarp_core.envs.gym_suite` puts any gymnasium env that renders rgb_array through the same pipeline.
"""

from __future__ import annotations

import math
from typing import Callable, Optional, Tuple

import gymnasium as gym
import numpy as np

from tarp_core.envs.distractors import DistractorSpec, NoDistractor, composite, make_distractor
from tarp_core.errors import BadInput


class AreaResize:
    """Area-average resizing of (n_rows, n_cols[, C]) frames to (size, size[, C]), as a few weighted row
    gathers.

    Each output pixel averages its share of the input rows and columns. With at most
    ceil(n_in / size) + 1 inputs per output, gathers beat a BLAS matrix product (which,
    with its threads contending for busy cores, measured 35 ms a frame here). One gather per tap,
    accumulated in tap order, adds the same terms in the same order as one gather of all taps
    summed over the tap axis (the same bytes out), without its (size, taps, n_cols) temporary:
    2.4x faster on a 120x160 game frame, 2-8x on 400x600 and 500x500 RGB renders.
    """

    def __init__(self, n_rows: int, n_cols: int, size: int):
        self.rows = self._taps(n_rows, size)
        self.cols = self._taps(n_cols, size)

    @staticmethod
    def _taps(n_in: int, n_out: int):
        """(index, weight) arrays of shape (n_out, taps): the inputs of each output and their shares."""
        edges = np.linspace(0.0, n_in, n_out + 1)
        taps = int(math.ceil(n_in / n_out)) + 1
        index, weight = np.zeros((n_out, taps), np.int64), np.zeros((n_out, taps), np.float32)
        for i in range(n_out):
            lo, hi = edges[i], edges[i + 1]
            for k, j in enumerate(range(int(math.floor(lo)), min(int(math.ceil(hi)), n_in))):
                index[i, k], weight[i, k] = j, (min(hi, j + 1) - max(lo, j)) / (hi - lo)
        return index, weight

    def __call__(self, frame: np.ndarray) -> np.ndarray:
        (ri, rw), (ci, cw) = self.rows, self.cols
        channels = (1,) * (frame.ndim - 2)  # a colour axis, if any, rides along
        x = frame.astype(np.float32)
        rows = x[ri[:, 0]] * rw[:, 0].reshape((-1, 1) + channels)             # (size, n_cols[, C])
        for k in range(1, ri.shape[1]):
            rows += x[ri[:, k]] * rw[:, k].reshape((-1, 1) + channels)
        out = rows[:, ci[:, 0]] * cw[:, 0].reshape((1, -1) + channels)        # (size, size[, C])
        for k in range(1, ci.shape[1]):
            out += rows[:, ci[:, k]] * cw[:, k].reshape((1, -1) + channels)
        return (out + 0.5).clip(0, 255).astype(np.uint8)


class PixelObservation:
    """A suite env's pixel observations: its scene rendered, resized, composited and stacked.

    `render() -> (h, w, channels) or (h, w) uint8` draws the scene as it is now. `distractors`
    is a spec (tarp_core.envs.distractors) or None for a scene with its own clutter and no
    video (the spec is then "none"). `scene(scale, keyed)` builds the camera and colour
    distractions of a spec with a difficulty (None: the suite has none, and refuses one).
    """

    def __init__(self, render: Callable[[], np.ndarray], image_size: int, frame_stack: int, channels: int = 3,
                 distractors: Optional[str] = "images", split: str = "train", scene: Optional[Callable] = None):
        self._render = render
        self.image_size, self.frame_stack, self.channels = int(image_size), int(frame_stack), int(channels)
        spec = DistractorSpec("none") if distractors is None else DistractorSpec.parse(distractors)
        self.distractor = (NoDistractor() if distractors is None
                           else make_distractor(spec, image_size=self.image_size, split=split))
        self.distractors = str(spec)  # canonical spec, e.g. for dataset attrs
        self.difficulty = spec.difficulty
        self.keyed = self.distractor.num_videos > 0   # whether the renderer must paint the key colour
        self.scene = None  # camera and colour distractions, with a difficulty
        if self.difficulty:
            if scene is None:
                raise BadInput(f"distractor spec {self.distractors!r}: this suite has no camera and colour "
                               f"distractions; a difficulty works on dmc and metaworld (give the spec without @...)")
            self.scene = scene(self.difficulty, self.keyed)
        self.observation_space = gym.spaces.Box(
            0, 255, (self.frame_stack * self.channels, self.image_size, self.image_size), np.uint8)
        self.background_id = -1
        self.t = 0  # agent steps since the reset: the distractor video's frame index
        self._resize: Optional[Tuple[tuple, AreaResize]] = None
        self._frames: Optional[np.ndarray] = None  # (frame_stack, C, H, W)

    def reset(self, rng: np.random.Generator, seeded: bool) -> int:
        """Start an episode: rewind the video clock and pick the episode's video; its background id."""
        self.t = 0
        if seeded:  # a seeded reset shows the same video whatever came before
            self.distractor.background_id = -1
        self.background_id = self.distractor.reset(rng)
        if self.scene is not None:  # its own generator, so its per-step draws leave the env's alone
            self.scene.reset(np.random.default_rng(int(rng.integers(2**63))))
        return self.background_id

    def _fit(self, frame: np.ndarray) -> np.ndarray:
        if frame.shape[:2] == (self.image_size, self.image_size):
            return frame
        if self._resize is None or self._resize[0] != frame.shape[:2]:
            self._resize = (frame.shape[:2], AreaResize(frame.shape[0], frame.shape[1], self.image_size))
        return self._resize[1](frame)

    def frame(self) -> np.ndarray:
        """The current (H, W, C) (or (H, W) grey) uint8 frame, resized, with the distractor composited."""
        frame = self._fit(self._render())
        return composite(frame, self.distractor.frame(self.t))

    def observe(self, first: bool):
        """(stacked observation copy, newest frame (C, H, W)). `first`: the reset's observation (fills the
        stack); otherwise a step's (the video moves on one frame)."""
        if not first:
            self.t += 1
            if self.scene is not None:
                self.scene.step()
        frame = self.frame()
        frame = frame[None] if frame.ndim == 2 else frame.transpose(2, 0, 1)  # (C, H, W)
        if first or self._frames is None:
            self._frames = np.repeat(frame[None], self.frame_stack, axis=0)
        else:
            self._frames[:-1] = self._frames[1:]
            self._frames[-1] = frame
        return self._frames.reshape(-1, self.image_size, self.image_size).copy(), frame


def observe(pixels: Optional[PixelObservation], state: np.ndarray, info: dict, first: bool):
    """An env's (observation, info): the pixel stack, with the newest frame as info["frame"], or (for an
    env observing "state", which has no pixels) a copy of the state vector."""
    if pixels is None:
        return state.copy(), info
    obs, info["frame"] = pixels.observe(first)
    return obs, info
