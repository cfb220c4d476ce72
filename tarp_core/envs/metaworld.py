"""The `metaworld` suite: Distracting Meta-World (the paper's 15 pretraining and 6 target tasks).

Each task is Meta-World v3's `<task>-v3` environment with its goal observable (the MT1 setting),
seen through the `corner` camera at 64x64. Every episode sets one of the task's 50 MT1 training
goals (object and goal positions), picked by the env's seeded generator, as Meta-World's MT1
benchmark does with its task-select wrapper.

Pixels come from one fast render per agent step (metaworld_render.py). The corner camera's up axis
points down in the model, so its frames are turned by 180 degrees (flipping both axes gives the
upright view the camera would have, not a mirror image). With a distractor, the floor plane under
the table and the skybox are keyed, so the video shows behind the robot, the table and the
objects; with `none` the scene keeps its own floor and sky. A spec with a difficulty (`images@hard`)
also moves the corner camera and shifts the robot's, table's, objects' (and, when it is not keyed,
the floor's) colours as Distracting Control does (scene_distractions.py).

Episodes are Meta-World's 500 env steps (`max_path_length`), 250 agent steps at action repeat 2;
the env never terminates (success does not end an episode), it truncates. `info["success"]` is 1.0
when Meta-World reported success at any env step of the agent step (its evaluation counts an
episode successful when any step succeeds), and 0.0 after a reset.
"""

from __future__ import annotations

import functools
import warnings

import gymnasium as gym
import numpy as np

from tarp_core.envs.distractors import KEY_COLOUR
from tarp_core.envs.pixels import PixelObservation, observe
from tarp_core.envs.suite import Suite

PRETRAIN_TASKS = ("button-press", "button-press-topdown", "button-press-topdown-wall", "plate-slide",
                  "plate-slide-back", "plate-slide-side", "handle-pull", "handle-pull-side", "handle-press",
                  "door-open", "door-lock", "coffee-button", "coffee-push", "push", "push-back")
TARGET_TASKS = ("button-press-wall", "plate-slide-back-side", "handle-press-side", "door-unlock", "coffee-pull",
                "push-wall")
CAMERA = "corner"
MT1_SEED = 0  # fixes the 50 goals of each task's MT1 training set, the same in every process
EPISODE_ENV_STEPS = 500  # Meta-World's max_path_length


def v3_name(task: str) -> str:
    return f"{task}-v3"


def _import_metaworld():
    with warnings.catch_warnings():  # gymnasium's registration warnings say nothing about this use
        warnings.simplefilter("ignore")
        import metaworld

    return metaworld


@functools.lru_cache(maxsize=None)
def mt1_tasks(task: str) -> tuple:
    """The task's 50 MT1 training goals (Meta-World `Task`s), built once per process (about 0.7 s)."""
    metaworld = _import_metaworld()
    return tuple(metaworld.MT1(v3_name(task), seed=MT1_SEED).train_tasks)


def _episode_success(info: dict) -> float:
    return float(bool(info.get("success", 0.0)))


class MetaWorldEnv(gym.Env):
    """Gymnasium view of one Meta-World task with goal randomisation, action repeat, frame stacking
    and distractors. Pixel observations are uint8 (frame_stack*3, H, W), oldest frame first."""

    metadata = {"render_modes": []}

    def __init__(self, task, seed=0, image_size=64, frame_stack=3, action_repeat=2,
                 distractors="images", observation="pixels", split="train"):
        if observation not in ("pixels", "state"):
            raise ValueError(f"observation must be 'pixels' or 'state', not {observation!r}")
        from metaworld.env_dict import ALL_V3_ENVIRONMENTS

        self.task = task
        self.observation_kind = observation
        self.image_size = image_size
        self.frame_stack = frame_stack
        self.action_repeat = action_repeat
        self._tasks = mt1_tasks(task)
        self._env = ALL_V3_ENVIRONMENTS[v3_name(task)]()
        self._env.set_task(self._tasks[0])  # Meta-World refuses any call before a task is set
        self._rng = np.random.default_rng(seed)
        low, high = self._env.action_space.low, self._env.action_space.high
        self.action_space = gym.spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)
        self.action_space.seed(seed)
        self.state_dim = int(self._env.observation_space.shape[0])
        self.max_env_steps = int(self._env.max_path_length)
        if observation == "state":
            self.observation_space = gym.spaces.Box(-np.inf, np.inf, (self.state_dim,), np.float32)
            self.pixels = None
            self.distractors = None
        else:
            self.pixels = PixelObservation(self._render_scene, image_size, frame_stack, channels=3,
                                           distractors=distractors, split=split, scene=self._scene_distractions)
            self.observation_space = self.pixels.observation_space
            self.distractors = self.pixels.distractors  # canonical spec, e.g. for dataset attrs
        self._renderer = None
        self._background_id = -1
        self.goal_index = -1

    # rendering -------------------------------------------------------------
    def _scene_distractions(self, scale, keyed):
        from tarp_core.envs.metaworld_render import floor_material
        from tarp_core.envs.scene_distractions import SceneDistractions

        keyed_floor = [floor_material(self._env.model)] if keyed else []  # its key colour must stay exact
        return SceneDistractions(self._env.model, CAMERA, scale, substeps=self.action_repeat, above_only=True,
                                 skip_materials=keyed_floor)

    def _render_scene(self) -> np.ndarray:
        if self._renderer is None:
            from tarp_core.envs.metaworld_render import KeyedRenderer

            self._renderer = KeyedRenderer(self._env.model, self.image_size, CAMERA,
                                           key_colour=KEY_COLOUR if self.pixels.keyed else None, upside_down=True)
        if self.pixels.scene is not None:
            self.pixels.scene.apply(self._env.data)
        return self._renderer.render(self._env.data)

    def render_frame(self) -> np.ndarray:
        """The current (H, W, 3) uint8 frame with the distractor composited."""
        return self.pixels.frame()

    # gymnasium API -----------------------------------------------------------
    def _observe(self, mw_obs, success: float, first: bool):
        state = np.asarray(mw_obs, np.float32)
        info = {"state": state, "background_id": self._background_id, "success": success}
        return observe(self.pixels, state, info, first)

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self.goal_index = int(self._rng.integers(len(self._tasks)))
        self._env.set_task(self._tasks[self.goal_index])
        if self.pixels is not None:
            self._background_id = self.pixels.reset(self._rng, seeded=seed is not None)
        mw_obs, _ = self._env.reset()
        return self._observe(mw_obs, 0.0, first=True)

    def step(self, action):
        action = np.clip(np.asarray(action, dtype=np.float64), self.action_space.low, self.action_space.high)
        reward, success, truncated = 0.0, 0.0, False
        for _ in range(self.action_repeat):
            mw_obs, r, _, _, info = self._env.step(action)
            reward += float(r)
            success = max(success, _episode_success(info))
            # Meta-World's own flag is False after a simulation instability and stepping past
            # max_path_length raises, so the length decides.
            truncated = self._env.curr_path_length >= self.max_env_steps
            if truncated:
                break
        obs, info = self._observe(mw_obs, success, first=False)
        return obs, reward, False, truncated, info

    def close(self):
        renderer = getattr(self, "_renderer", None)
        if renderer is not None:
            self._renderer = None
            renderer.close()
        env = getattr(self, "_env", None)
        if env is not None:
            env.close()


def make_env(task, seed=0, image_size=64, frame_stack=3, action_repeat=2, distractors="images",
             observation="pixels", split="train"):
    return MetaWorldEnv(task, seed=seed, image_size=image_size, frame_stack=frame_stack,
                        action_repeat=action_repeat, distractors=distractors, observation=observation, split=split)


SUITE = Suite(name="metaworld", pretrain_tasks=PRETRAIN_TASKS, target_tasks=TARGET_TASKS,
              image_size=64, frame_stack=3, action_repeat=2, channels=3, make_env=make_env)
