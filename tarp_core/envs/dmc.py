"""The `dmc` suite: Distracting DMControl walker (stand, walk, walk_back, run).

walk_back is walk with the sign of the horizontal speed inverted (paper appendix A).
Pixels come from one fast MuJoCo render per agent step (no multisampling, no
shadows or reflections); with a distractor the skybox is painted one key colour once,
and keyed pixels are replaced by the distractor video frame in numpy, so the video
shows in the sky while the floor and the walker stay opaque. With `none` the skybox
keeps its own texture.

A spec with a difficulty (`images@hard`) also moves camera 0 and shifts the walker's and the floor's
colours as Distracting Control does for the walker (scene_distractions.py; its
`limit_to_upper_quadrant`, the camera moving once per control step).
"""

import atexit
import collections
import weakref

import gymnasium as gym
import numpy as np
from dm_control import suite as dm_suite
from dm_control.rl import control
from dm_control.suite import walker
from dm_control.utils import rewards

from tarp_core.envs.distractors import KEY_COLOUR
from tarp_core.envs.pixels import PixelObservation, observe
from tarp_core.envs.suite import Suite

TASKS = ("stand", "walk", "walk_back", "run")
CAMERA = 0  # "side": tracks the walker's centre of mass
EPISODE_CONTROL_STEPS = 1000  # dm_control's walker: 25 s at 0.025 s per control step


class BackwardWalker(walker.PlanarWalker):
    """The walk task rewarding speed in the -x direction."""

    def get_reward(self, physics):
        standing = rewards.tolerance(physics.torso_height(), bounds=(walker._STAND_HEIGHT, float("inf")),
                                     margin=walker._STAND_HEIGHT / 2)
        upright = (1 + physics.torso_upright()) / 2
        stand_reward = (3 * standing + upright) / 4
        move_reward = rewards.tolerance(-physics.horizontal_velocity(), bounds=(self._move_speed, float("inf")),
                                        margin=self._move_speed / 2, value_at_margin=0.5, sigmoid="linear")
        return stand_reward * (5 * move_reward + 1) / 6


def load_dm_env(task: str, seed: int) -> control.Environment:
    """The dm_control environment of one walker task."""
    if task == "walk_back":
        physics = walker.Physics.from_xml_string(*walker.get_model_and_assets())
        return control.Environment(physics, BackwardWalker(move_speed=walker._WALK_SPEED, random=seed),
                                   time_limit=walker._DEFAULT_TIME_LIMIT, control_timestep=walker._CONTROL_TIMESTEP)
    return dm_suite.load("walker", task, task_kwargs={"random": seed})


def flat_state(observation: collections.OrderedDict) -> np.ndarray:
    """orientations (14), height (1), velocity (9) as one float32 vector."""
    return np.concatenate([np.asarray(v, dtype=np.float32).ravel() for v in observation.values()])


def _paint_skybox(model, colour) -> None:
    """Paint every skybox texture one flat colour (uploaded when the render context is made)."""
    import mujoco

    for i in range(model.ntex):
        if model.tex_type[i] != mujoco.mjtTexture.mjTEXTURE_SKYBOX:
            continue
        nch = model.tex_nchannel[i]
        adr, size = model.tex_adr[i], model.tex_width[i] * model.tex_height[i] * nch
        model.tex_data[adr:adr + size] = np.tile(np.array(colour[:nch], np.uint8), size // nch)


# Renderers not closed by env.close() must be closed before MuJoCo's own atexit hook terminates the
# EGL display; otherwise their __del__ raises EGLError tracebacks at interpreter exit. atexit runs
# hooks last-registered-first, and MuJoCo registers its hook when the first context is made, so ours
# is registered right after the first renderer exists.
_LIVE_RENDERERS = weakref.WeakSet()
_exit_hook_registered = False


def _track_renderer(renderer) -> None:
    global _exit_hook_registered
    _LIVE_RENDERERS.add(renderer)
    if not _exit_hook_registered:
        atexit.register(_close_live_renderers)
        _exit_hook_registered = True


def _close_live_renderers() -> None:
    for renderer in list(_LIVE_RENDERERS):
        try:
            renderer.close()
        except Exception:  # the GL state is going away anyway; never print at exit
            pass
    _LIVE_RENDERERS.clear()


class WalkerEnv(gym.Env):
    """Gymnasium view of a walker task with action repeat, frame stacking and distractors."""

    metadata = {"render_modes": []}

    def __init__(self, task, seed=0, image_size=64, frame_stack=3, action_repeat=2,
                 distractors="images", observation="pixels", split="train"):
        if observation not in ("pixels", "state"):
            raise ValueError(f"observation must be 'pixels' or 'state', not {observation!r}")
        self.task = task
        self.observation_kind = observation
        self.image_size = image_size
        self.frame_stack = frame_stack
        self.action_repeat = action_repeat
        self._env = load_dm_env(task, seed)
        self._rng = np.random.default_rng(seed)
        action_spec = self._env.action_spec()
        self.action_space = gym.spaces.Box(action_spec.minimum.astype(np.float32),
                                           action_spec.maximum.astype(np.float32), dtype=np.float32)
        state_dim = sum(int(np.prod(s.shape)) for s in self._env.observation_spec().values())
        self.state_dim = state_dim
        self._renderer = None
        if observation == "state":
            self.observation_space = gym.spaces.Box(-np.inf, np.inf, (state_dim,), np.float32)
            self.pixels = None
            self.distractors = None
        else:
            self.pixels = PixelObservation(self._render_scene, image_size, frame_stack, channels=3,
                                           distractors=distractors, split=split, scene=self._scene_distractions)
            self.observation_space = self.pixels.observation_space
            self.distractors = self.pixels.distractors  # canonical spec, e.g. for dataset attrs
        self._background_id = -1

    # rendering -------------------------------------------------------------
    def _scene_distractions(self, scale, keyed):
        from tarp_core.envs.scene_distractions import SceneDistractions

        return SceneDistractions(self._env.physics.model.ptr, CAMERA, scale, substeps=self.action_repeat,
                                 upper_quadrant=True)

    def _make_renderer(self):
        import mujoco

        model = self._env.physics.model.ptr
        model.vis.quality.offsamples = 0  # multisampling would blur the colour key's edge
        keyed = self.pixels.keyed
        if keyed:
            _paint_skybox(model, KEY_COLOUR)
        renderer = mujoco.Renderer(model, self.image_size, self.image_size)
        _track_renderer(renderer)
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_FOG] = 0  # fog would turn the sky black
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = 1
        if keyed:  # haze would tint the key colour near the horizon
            renderer.scene.flags[mujoco.mjtRndFlag.mjRND_HAZE] = 0
        return renderer

    def _render_scene(self) -> np.ndarray:
        if self._renderer is None:
            self._renderer = self._make_renderer()
        data = self._env.physics.data.ptr
        if self.pixels.scene is not None:
            self.pixels.scene.apply(data)
        self._renderer.update_scene(data, camera=CAMERA)
        return self._renderer.render()

    def render_frame(self) -> np.ndarray:
        """The current (H, W, 3) uint8 frame with the distractor composited."""
        return self.pixels.frame()

    # gymnasium API -----------------------------------------------------------
    def _observe(self, time_step, first: bool):
        state = flat_state(time_step.observation)
        info = {"state": state, "background_id": self._background_id}
        return observe(self.pixels, state, info, first)

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
            self._env.task._random = np.random.RandomState(seed)
        if self.pixels is not None:
            self._background_id = self.pixels.reset(self._rng, seeded=seed is not None)
        return self._observe(self._env.reset(), first=True)

    def step(self, action):
        action = np.asarray(action, dtype=np.float64)
        reward = 0.0
        for _ in range(self.action_repeat):
            time_step = self._env.step(action)
            reward += time_step.reward or 0.0
            if time_step.last():
                break
        obs, info = self._observe(time_step, first=False)
        # The walker never terminates; the time limit truncates the episode.
        return obs, float(reward), False, bool(time_step.last()), info

    def close(self):
        renderer = getattr(self, "_renderer", None)
        if renderer is not None:
            self._renderer = None
            _LIVE_RENDERERS.discard(renderer)
            renderer.close()


def make_env(task, seed=0, image_size=64, frame_stack=3, action_repeat=2, distractors="images",
             observation="pixels", split="train"):
    return WalkerEnv(task, seed=seed, image_size=image_size, frame_stack=frame_stack,
                     action_repeat=action_repeat, distractors=distractors, observation=observation, split=split)


SUITE = Suite(name="dmc", pretrain_tasks=("stand", "walk", "walk_back"), target_tasks=("run",),
              image_size=64, frame_stack=3, action_repeat=2, channels=3, make_env=make_env)
