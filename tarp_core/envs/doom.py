"""The `doom` suite: ViZDoom's `deathmatch` scenario with the paper's reward weightings as tasks.

The paper uses the "D3 battle" map of Dosovitskiy & Koltun (2017); it does not ship with the
vizdoom wheel, and `deathmatch` (an arena with monsters that keep coming, health, ammunition
and weapons lying around) is the closest scenario that does. Tasks are weightings of the
changes of ammunition, health and frags (tarp_core.envs.doom_reward): pretraining
`frags` (0,0,1), `health` (0,1,0), `ammo_health_no_frags` (1,1,-1); target `balanced`
(0.5,0.5,1).

Measurements, read from the game after every step:
- ammunition: AMMO2, the bullets of pistol and chaingun (the player starts with the pistol);
- health: HEALTH, clamped at 0, so a death costs the health that was left, not the overkill
  the engine reports (it reads -35 after a hard hit);
- frags: the monsters the player killed. FRAGCOUNT counts kills of other players and stays 0 in
  this single-player scenario, and KILLCOUNT counts every monster death, also those monsters
  cause each other (measured: 0-13 per episode for a player that never fires). So a step's
  KILLCOUNT increase is the player's only when the player dealt damage in that step
  (DAMAGECOUNT rose; a kill happens in the tic of the killing hit), and it counts at most as
  many frags as the player made hits (HITCOUNT). Measured over three episodes of the hunting
  expert: 28 of 46 monster deaths credited to the player; 0 of 22 for one that never fires.

Observations: the game renders 160x120 grey frames (HUD off, weapon shown), area-averaged to
`image_size` x `image_size`; `frame_stack` (4) of them are stacked, uint8 (frame_stack, H, W),
oldest first. Actions: `Discrete(len(ACTIONS))`, each a small set of buttons held for
`action_repeat` (1) tics. An episode ends when the player dies (terminated) or after the
scenario's 4200 tics (truncated).

`info["state"]` is a float32 vector of STATE_FIELDS: the measurements, armour, position and
heading, and, for each kind of labelled object (OBJECT_KINDS), how many are visible and where
the nearest visible one lies in the agent's frame (map units ahead, map units to the left;
0 when none is visible). Visibility comes from the game's labels buffer (objects drawn on
screen), so the state, like the pixels, does not see through walls. The scripted experts
(tarp_core.policies.doom_experts) act on it in map units; the oracle baseline reads it divided by
STATE_SCALE (each field's typical magnitude).

Distractors: ViZDoom's visual clutter is the game's own (wall and floor textures, monster,
item and weapon sprites, muzzle flashes). Every distractor spec is still parsed, so a
malformed one is refused, but no video is composited: `images`, `noise` and `davis:<dir>` are
accepted and ignored, `env.distractors` is always "none", and `info["background_id"]` is the
constant 0 (one map whose textures never change).

ViZDoom runs the game as a separate engine process (tarp_core.envs.doom_engine): `close()` ends it, a
guard process ends it when the controlling process dies without closing it, and a watchdog kills it
when it stops answering (a start is then tried again; another call raises EngineHung).
"""

import math
from typing import Dict, Tuple

import gymnasium as gym
import numpy as np

from tarp_core.envs.doom_engine import Engine
from tarp_core.envs.doom_reward import PRETRAIN_TASKS, TARGET_TASKS, Measurements, doom_reward, task_weights
from tarp_core.envs.pixels import PixelObservation, observe
from tarp_core.envs.suite import Suite, reset_seed
from tarp_core.errors import BadInput

INSTALL_HINT = "the doom suite needs ViZDoom, which is not installed: pip install 'tarp[doom]'"
SCENARIO = "deathmatch.cfg"
EPISODE_TICS = 4200  # the scenario's episode_timeout
BACKGROUND_ID = 0

# The buttons the game is given; every discrete action holds a few of them.
BUTTONS = ("ATTACK", "MOVE_FORWARD", "MOVE_BACKWARD", "MOVE_LEFT", "MOVE_RIGHT", "TURN_LEFT", "TURN_RIGHT")
ACTIONS: Tuple[Tuple[str, Tuple[str, ...]], ...] = (
    ("forward", ("MOVE_FORWARD",)),
    ("backward", ("MOVE_BACKWARD",)),
    ("turn_left", ("TURN_LEFT",)),
    ("turn_right", ("TURN_RIGHT",)),
    ("forward_left", ("MOVE_FORWARD", "TURN_LEFT")),
    ("forward_right", ("MOVE_FORWARD", "TURN_RIGHT")),
    ("strafe_left", ("MOVE_LEFT",)),
    ("strafe_right", ("MOVE_RIGHT",)),
    ("attack", ("ATTACK",)),
    ("attack_left", ("ATTACK", "TURN_LEFT")),
    ("attack_right", ("ATTACK", "TURN_RIGHT")),
)
ACTION_NAMES = tuple(name for name, _ in ACTIONS)
ACTION = {name: i for i, name in enumerate(ACTION_NAMES)}
BUTTON_VALUES = tuple(tuple(float(b in held) for b in BUTTONS) for _, held in ACTIONS)

# Labelled objects in the state, by kind. Bullets are what AMMO2 counts (clips, clip boxes, the
# chaingun, backpacks); other pickups are shells, rockets, cells, armour and the other weapons.
BULLET_ITEMS = frozenset({"Clip", "ClipBox", "Chaingun", "Backpack"})
PICKUP_CATEGORIES = frozenset({"Ammo", "Weapon", "Armor", "Powerup"})
OBJECT_KINDS = ("enemy", "health", "bullets", "pickup")
MEASURED = ("health", "ammo", "frags", "armor", "x", "y", "sin_angle", "cos_angle")
STATE_FIELDS = MEASURED + tuple(f"{kind}_{part}" for kind in OBJECT_KINDS for part in ("count", "forward", "left"))
STATE_INDEX = {name: i for i, name in enumerate(STATE_FIELDS)}
# Each field's typical magnitude, for the oracle (Suite.state_scale), rounded from the scripted experts'
# pretraining data (150 episodes, 232,555 steps): health std 24 (max 104), ammo 69 (max 200), frags 2.5,
# armour 83, x and y 400-600 (max 1264), visible objects per kind up to 38, the nearest's offsets std
# 76-376 map units (max about 1600). Raw, the positions are hundreds of times the angle's sine and cosine.
_MEASURED_SCALE = {"health": 100.0, "ammo": 100.0, "frags": 10.0, "armor": 100.0, "x": 1000.0, "y": 1000.0,
                   "sin_angle": 1.0, "cos_angle": 1.0}
STATE_SCALE = tuple(_MEASURED_SCALE.get(name, 10.0 if name.endswith("_count") else 500.0) for name in STATE_FIELDS)
GAME_VARIABLES = ("AMMO2", "HEALTH", "KILLCOUNT", "HITCOUNT", "DAMAGECOUNT", "ARMOR", "POSITION_X", "POSITION_Y",
                  "ANGLE")


def require_vizdoom():
    """The vizdoom module; BadInput saying how to install it when it is missing."""
    try:
        import vizdoom
    except ImportError:
        raise BadInput(INSTALL_HINT) from None
    return vizdoom


def object_kind(label) -> str:
    """Which OBJECT_KINDS entry a label belongs to, or "" for the player, effects and the rest."""
    if label.object_category == "Monster":
        return "enemy"
    if label.object_category == "Health":
        return "health"
    if label.object_name in BULLET_ITEMS:
        return "bullets"
    if label.object_category in PICKUP_CATEGORIES:
        return "pickup"
    return ""


def _resolution(vzd, image_size: int):
    """The smallest 4:3 render at least as tall as the observation."""
    for width, height in ((160, 120), (320, 240), (640, 480)):
        if height >= image_size or width == 640:
            return getattr(vzd.ScreenResolution, f"RES_{width}X{height}"), (height, width)
    raise AssertionError("unreachable")


class DoomEnv(gym.Env):
    """Gymnasium view of the deathmatch scenario under one reward weighting."""

    metadata = {"render_modes": []}

    def __init__(self, task, seed=0, image_size=64, frame_stack=4, action_repeat=1, distractors="none",
                 observation="pixels", split="train"):
        from tarp_core.envs.distractors import DistractorSpec

        vzd = require_vizdoom()
        if observation not in ("pixels", "state"):
            raise ValueError(f"observation must be 'pixels' or 'state', not {observation!r}")
        DistractorSpec.parse(distractors)  # refused when malformed; otherwise the game's own textures show
        self.task = task
        self.weights = task_weights(task)
        self.observation_kind = observation
        self.image_size, self.frame_stack, self.action_repeat = int(image_size), int(frame_stack), int(action_repeat)
        self.distractors = "none"
        self.split = split
        self.state_dim = len(STATE_FIELDS)
        self.action_space = gym.spaces.Discrete(len(ACTIONS))
        self.pixels = None
        if observation == "state":
            self.observation_space = gym.spaces.Box(-np.inf, np.inf, (self.state_dim,), np.float32)
        else:  # the game's own clutter, no video: grey frames, area-averaged to image_size
            self.pixels = PixelObservation(lambda: self._screen, self.image_size, self.frame_stack, channels=1,
                                           distractors=None)
            self.observation_space = self.pixels.observation_space
        self._rng = np.random.default_rng(seed)
        self._game, (height, width) = self._make_game(vzd, seed)
        self._vars = [getattr(vzd.GameVariable, name) for name in GAME_VARIABLES]
        self._screen = np.zeros((height, width), np.uint8)  # the last screen the game showed
        self._measurements = Measurements(0.0, 0.0, 0.0)
        self._frags, self._last_counts = 0.0, None

    def _make_game(self, vzd, seed):
        """The started game (through its Engine) and the (height, width) of its screen."""
        import os

        resolution, shape = _resolution(vzd, self.image_size)

        def build():
            game = vzd.DoomGame()
            game.load_config(os.path.join(vzd.scenarios_path, SCENARIO))
            game.set_screen_resolution(resolution)
            game.set_screen_format(vzd.ScreenFormat.GRAY8)
            game.set_window_visible(False)
            game.set_sound_enabled(False)
            game.set_render_hud(False)
            game.set_render_crosshair(False)
            game.set_render_weapon(True)
            game.set_labels_buffer_enabled(True)  # object labels: the state's visible objects, the experts' eyes
            game.set_available_buttons([getattr(vzd.Button, b) for b in BUTTONS])
            game.set_available_game_variables([getattr(vzd.GameVariable, v) for v in GAME_VARIABLES])
            game.set_episode_timeout(EPISODE_TICS)
            game.set_mode(vzd.Mode.PLAYER)
            game.set_seed(int(seed) % 2**32)
            return game

        self._engine = Engine(build)
        self._engine.start()
        return self._engine.game, shape

    # observations --------------------------------------------------------------
    def _read(self) -> Dict[str, float]:
        """The game variables now, with HEALTH clamped at 0 and FRAGS the player's kills so far."""
        values = dict(zip(GAME_VARIABLES, (self._game.get_game_variable(v) for v in self._vars)))
        values["HEALTH"] = max(values["HEALTH"], 0.0)
        last = self._last_counts
        if last is not None:
            kills = values["KILLCOUNT"] - last["KILLCOUNT"]
            if kills > 0 and values["DAMAGECOUNT"] > last["DAMAGECOUNT"]:
                self._frags += min(kills, max(values["HITCOUNT"] - last["HITCOUNT"], 1.0))
        self._last_counts = values
        values["FRAGS"] = self._frags
        return values

    def _state(self, values, labels) -> np.ndarray:
        angle = math.radians(values["ANGLE"])
        cos, sin = math.cos(angle), math.sin(angle)
        x, y = values["POSITION_X"], values["POSITION_Y"]
        state = np.zeros(len(STATE_FIELDS), np.float32)
        state[:len(MEASURED)] = (values["HEALTH"], values["AMMO2"], values["FRAGS"], values["ARMOR"], x, y,
                                 sin, cos)
        nearest = {}
        for label in labels:
            kind = object_kind(label)
            if not kind:
                continue
            dx, dy = label.object_position_x - x, label.object_position_y - y
            forward, left = dx * cos + dy * sin, -dx * sin + dy * cos
            state[STATE_INDEX[f"{kind}_count"]] += 1
            distance = forward * forward + left * left
            if kind not in nearest or distance < nearest[kind][0]:
                nearest[kind] = (distance, forward, left)
        for kind, (_, forward, left) in nearest.items():
            state[STATE_INDEX[f"{kind}_forward"]] = forward
            state[STATE_INDEX[f"{kind}_left"]] = left
        return state

    def _observe(self, first: bool):
        game_state = self._game.get_state()  # None once the episode is over: the last frame stays
        labels = ()
        if game_state is not None:
            self._screen = game_state.screen_buffer
            labels = game_state.labels
        values = self._read()
        self._measurements = Measurements(values["AMMO2"], values["HEALTH"], values["FRAGS"])
        state = self._state(values, labels)
        info = {"state": state, "background_id": BACKGROUND_ID, "measurements": self._measurements}
        return observe(self.pixels, state, info, first)

    # gymnasium API ---------------------------------------------------------------
    def reset(self, *, seed=None, options=None):
        self._rng, seed = reset_seed(self._rng, seed)
        self._game.set_seed(int(seed) % 2**32)
        self._engine.call("new_episode", self._game.new_episode)
        self._frags, self._last_counts = 0.0, None
        return self._observe(first=True)

    def step(self, action):
        action = int(action)
        if not 0 <= action < len(ACTIONS):
            raise ValueError(f"doom action must be an integer in [0, {len(ACTIONS)}), got {action}")
        before = self._measurements
        self._engine.call("make_action", self._game.make_action, list(BUTTON_VALUES[action]), self.action_repeat)
        obs, info = self._observe(first=False)
        reward = doom_reward(self.weights, before, self._measurements)
        finished = self._game.is_episode_finished()
        terminated = bool(self._game.is_player_dead())
        return obs, reward, terminated, bool(finished and not terminated), info

    def close(self):
        engine = getattr(self, "_engine", None)
        if engine is not None:
            self._game = self._engine = None
            engine.close()


def make_env(task, seed=0, image_size=64, frame_stack=4, action_repeat=1, distractors="none",
             observation="pixels", split="train"):
    return DoomEnv(task, seed=seed, image_size=image_size, frame_stack=frame_stack, action_repeat=action_repeat,
                   distractors=distractors, observation=observation, split=split)


SUITE = Suite(name="doom", pretrain_tasks=PRETRAIN_TASKS, target_tasks=TARGET_TASKS, image_size=64,
              frame_stack=4, action_repeat=1, channels=1, make_env=make_env,
              discrete=True, state_scale=STATE_SCALE)
