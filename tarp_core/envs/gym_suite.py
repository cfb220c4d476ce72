"""`gym:<id>`: any registered gymnasium env that renders rgb_array, as a one-task suite.

    tarp collect --env gym:Pendulum-v1 --tasks Pendulum-v1 --policy random
    tarp collect --env gym:CartPole-v1 --policy random --set env.image_size=32 --set env.frame_stack=4

The env is `gymnasium.make(<id>, render_mode="rgb_array")`; its rendered frames go through the same
pixel pipeline as every suite (tarp_core.envs.pixels): area-averaged to `image_size` x
`image_size` (a non-square render is squeezed to a square), uint8, `frame_stack` frames stacked
channels first, oldest first. Its one task is the env id (`--tasks <id>`, also the target task).
Defaults: image_size 64, frame_stack 3, action_repeat 1; `--set env.image_size=N`,
`--set env.frame_stack=K` and `--set env.action_repeat=R` change them (ENV_OPTIONS in
tarp_core.envs.registry).

- reward: the env's own, summed over the action repeat; terminated / truncated as the env says
  (gymnasium's registered time limit truncates).
- `info["state"]`: the env's own observation, flattened to float32 (classic control's observation
  *is* its low-dimensional state), so the oracle baseline and the probes work; with
  `observation="state"` it is the observation.
- `info["success"]`: 1.0 / 0.0 when the env reports `is_success` or `success` in its info (from
  the first agent step on which it has reported one, on every step and reset after); absent
  otherwise.
- distractors: an arbitrary env has no background to key a video into. The spec is parsed (a
  malformed one is refused), no video is shown, `env.distractors` is "none" and
  `info["background_id"]` is -1, as with `none` on the other suites.
- no expert: collect with `--policy random` or `checkpoint:<path>`.
"""

from __future__ import annotations

import functools

import gymnasium as gym
import numpy as np

from tarp_core.envs.pixels import PixelObservation, observe
from tarp_core.envs.suite import Suite, reset_seed
from tarp_core.errors import BadInput

PREFIX = "gym:"
IMAGE_SIZE, FRAME_STACK, ACTION_REPEAT = 64, 3, 1
SUCCESS_KEYS = ("is_success", "success")


def _spec(env_id: str):
    """gymnasium's spec of a registered env id; BadInput naming close registered ids otherwise."""
    import difflib

    try:
        return gym.spec(env_id)
    except gym.error.Error:
        close = difflib.get_close_matches(env_id, list(gym.registry), n=4)
        hint = f"; did you mean {', '.join(PREFIX + c for c in close)}?" if close else ""
        raise BadInput(f"unknown gymnasium env {env_id!r} (gym:<id> takes a registered gymnasium id, "
                       f"e.g. gym:CartPole-v1, gym:Pendulum-v1){hint}") from None


def _make(env_id: str, render: bool):
    _spec(env_id)
    try:
        return gym.make(env_id, render_mode="rgb_array" if render else None)
    except gym.error.Error as err:  # e.g. missing dependencies of the env (box2d, mujoco, ...)
        raise BadInput(f"gym:{env_id}: gymnasium cannot make it: {err}") from None


class GymPixelEnv(gym.Env):
    """A gymnasium env seen through tarp's pixel pipeline, with its observation as info["state"]."""

    metadata = {"render_modes": []}

    def __init__(self, env_id: str, seed: int = 0, image_size: int = IMAGE_SIZE, frame_stack: int = FRAME_STACK,
                 action_repeat: int = ACTION_REPEAT, distractors: str = "none", observation: str = "pixels",
                 split: str = "train"):
        from tarp_core.envs.distractors import DistractorSpec

        if observation not in ("pixels", "state"):
            raise ValueError(f"observation must be 'pixels' or 'state', not {observation!r}")
        DistractorSpec.parse(distractors)  # refused when malformed; otherwise nothing is composited
        self.task = env_id
        self.observation_kind = observation
        self.image_size, self.frame_stack, self.action_repeat = int(image_size), int(frame_stack), int(action_repeat)
        self._env = _make(env_id, render=observation == "pixels")
        self._env.action_space.seed(int(seed))
        self.action_space = self._env.action_space
        self._obs_space = self._env.observation_space
        self.state_dim = int(gym.spaces.flatdim(self._obs_space))
        self.pixels = None
        self.distractors = "none"
        if observation == "state":
            self.observation_space = gym.spaces.Box(-np.inf, np.inf, (self.state_dim,), np.float32)
        else:
            self.pixels = PixelObservation(self._render_scene, self.image_size, self.frame_stack, channels=3,
                                           distractors=None, split=split)
            self.observation_space = self.pixels.observation_space
        self._rng = np.random.default_rng(seed)
        self._reports_success = False

    def _render_scene(self) -> np.ndarray:
        frame = np.asarray(self._env.render())
        if frame.ndim != 3 or frame.shape[2] not in (3, 4) or frame.dtype != np.uint8:
            raise BadInput(f"gym:{self.task} renders {frame.dtype} frames of shape {frame.shape}; tarp needs "
                           f"rgb_array frames (H, W, 3) uint8")
        return np.ascontiguousarray(frame[..., :3])

    def _observe(self, env_obs, env_info: dict, first: bool):
        state = np.asarray(gym.spaces.flatten(self._obs_space, env_obs), np.float32)
        info = {"state": state, "background_id": -1}
        success = next((env_info[k] for k in SUCCESS_KEYS if k in env_info), None)
        self._reports_success = self._reports_success or success is not None
        if self._reports_success:
            info["success"] = float(bool(success)) if success is not None else 0.0
        return observe(self.pixels, state, info, first)

    def reset(self, *, seed=None, options=None):
        self._rng, seed = reset_seed(self._rng, seed)
        env_obs, env_info = self._env.reset(seed=int(seed), options=options)
        if self.pixels is not None:
            self.pixels.reset(self._rng, seeded=True)
        return self._observe(env_obs, env_info, first=True)

    def step(self, action):
        reward, terminated, truncated, success = 0.0, False, False, None
        for _ in range(self.action_repeat):
            env_obs, r, terminated, truncated, env_info = self._env.step(action)
            reward += float(r)
            for key in SUCCESS_KEYS:  # success at any env step of the agent step
                if key in env_info:
                    success = max(float(bool(env_info[key])), success or 0.0)
            if terminated or truncated:
                break
        info = dict(env_info)
        if success is not None:
            info["is_success"] = success
        obs, out_info = self._observe(env_obs, info, first=False)
        return obs, reward, bool(terminated), bool(truncated) and not terminated, out_info

    def close(self):
        env = getattr(self, "_env", None)
        if env is not None:
            self._env = None
            env.close()


def _no_expert(env_id: str):
    raise BadInput(f"gym:{env_id} has no expert policy; collect with --policy random or checkpoint:<path>")


@functools.lru_cache(maxsize=None)
def gym_suite(env_id: str) -> Suite:
    """The one-task suite `gym:<env_id>` (the env is made once to read its action space)."""
    env = _make(env_id, render=False)
    try:
        discrete = isinstance(env.action_space, gym.spaces.Discrete)
        if not discrete and not isinstance(env.action_space, gym.spaces.Box):
            raise BadInput(f"gym:{env_id} has actions {env.action_space}; tarp takes Box or Discrete actions")
    finally:
        env.close()

    def make_env(task, seed=0, image_size=IMAGE_SIZE, frame_stack=FRAME_STACK, action_repeat=ACTION_REPEAT,
                 distractors="none", observation="pixels", split="train"):
        return GymPixelEnv(task, seed=seed, image_size=image_size, frame_stack=frame_stack,
                           action_repeat=action_repeat, distractors=distractors, observation=observation,
                           split=split)

    return Suite(name=PREFIX + env_id, pretrain_tasks=(env_id,), target_tasks=(env_id,), image_size=IMAGE_SIZE,
                 frame_stack=FRAME_STACK, action_repeat=ACTION_REPEAT, channels=3, make_env=make_env,
                 expert=_no_expert, discrete=discrete)
