"""Scripted ViZDoom experts that act on the labelled objects in info["state"].

The paper collected its Doom data with pretrained DFP agents (Dosovitskiy & Koltun 2017)
whose goal weights were varied per task; those weights are not available here, so each
task gets a scripted player instead, built from a few behaviours that the game's object
labels make easy: aim at the nearest visible monster and shoot, walk to the nearest visible
item of a wanted kind, turn away from monsters, and explore (walk, turn away from walls when
stuck, look around now and then). The per-task mix makes the datasets hold different
behaviours, as the paper's varied DFP goals did:

- `frags` hunts: shoots every monster in view; fetches bullets only when they run low.
- `health` keeps its health: walks to health items, turns away from monsters and shoots only
  at those that come close (self-defence).
- `ammo_health_no_frags` gathers: walks to bullets and health items, never shoots (a kill costs).
- `balanced` (the target task) shoots monsters in view and fetches health or bullets when low.

The state layout is tarp_core.envs.doom.STATE_FIELDS; positions are map units in the
agent's frame (ahead, to the left), so a bearing is atan2(left, ahead).
"""

import math
from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np

from tarp_core.envs.doom import ACTION, STATE_INDEX

AIM_TOLERANCE_DEG = 3.0     # fire when the monster's centre is this close to straight ahead ...
AIM_HALF_WIDTH = 16.0       # ... or when the crosshair is within this many map units of it
FIRE_WHILE_TURNING_DEG = 12.0
STEER_DEG = 8.0             # walk straight at an item within this bearing, else turn while walking
STUCK_WINDOW = 12           # steps over which a walking player must have moved STUCK_DISTANCE
STUCK_DISTANCE = 12.0
TURN_STEPS = (10, 35)       # how long an escape or look-around turn lasts (uniform)
LOOK_AROUND_PROBABILITY = 0.01
FLEE_DISTANCE = 600.0       # monsters nearer than this are turned away from (when fleeing)
SELF_DEFENCE_DISTANCE = 250.0  # the health expert shoots only monsters this near
CHASE_STEPS = 6             # keep walking this long after a close item drops out of view (it was picked up)


@dataclass(frozen=True)
class Profile:
    """How one task's expert plays."""

    shoot_within: float               # aim at and shoot visible monsters nearer than this (map units)
    flee: bool                        # turn away from other near monsters
    seek: Tuple[str, ...]             # item kinds always walked to (OBJECT_KINDS names)
    seek_when_low: Tuple[str, ...] = ()
    low_health: float = 50.0          # below this health, "health" joins the sought kinds
    low_ammo: float = 10.0            # below this many bullets, "bullets" joins them


PROFILES = {
    "frags": Profile(shoot_within=math.inf, flee=False, seek=(), seek_when_low=("bullets",)),
    "health": Profile(shoot_within=SELF_DEFENCE_DISTANCE, flee=True, seek=("health",)),
    "ammo_health_no_frags": Profile(shoot_within=0.0, flee=True, seek=("bullets", "health")),
    "balanced": Profile(shoot_within=math.inf, flee=False, seek=(), seek_when_low=("health", "bullets"),
                        low_health=70.0),
}


def _get(state, name: str) -> float:
    return float(state[STATE_INDEX[name]])


def bearing(state, kind: str) -> Optional[Tuple[float, float]]:
    """(bearing in degrees, left positive; distance) of the nearest visible `kind`, or None."""
    if _get(state, f"{kind}_count") < 1:
        return None
    ahead, left = _get(state, f"{kind}_forward"), _get(state, f"{kind}_left")
    return math.degrees(math.atan2(left, ahead)), math.hypot(ahead, left)


class DoomExpert:
    """A scripted player for one task (see PROFILES); deterministic given the seed of reset()."""

    def __init__(self, task: str, seed: int = 0):
        if task not in PROFILES:
            from tarp_core.errors import unknown

            raise unknown("doom task", task, tuple(PROFILES))
        self.task, self.profile = task, PROFILES[task]
        self.name = f"doom-scripted:{task}"
        self.reset(seed)

    def reset(self, seed=None):
        self.rng = np.random.default_rng(seed)
        self.positions = []
        self.turn_left, self.turn_steps = True, 0
        self.chase = 0

    # behaviours ------------------------------------------------------------------
    def _shoot(self, state) -> Optional[int]:
        target = bearing(state, "enemy")
        if target is None or target[1] > self.profile.shoot_within:
            return None
        angle, distance = target
        on_target = abs(angle) <= AIM_TOLERANCE_DEG or distance * math.sin(math.radians(abs(angle))) <= AIM_HALF_WIDTH
        if on_target:
            return ACTION["attack"]
        if abs(angle) <= FIRE_WHILE_TURNING_DEG:
            return ACTION["attack_left" if angle > 0 else "attack_right"]
        return ACTION["turn_left" if angle > 0 else "turn_right"]

    def _flee(self, state) -> Optional[int]:
        threat = bearing(state, "enemy")
        if threat is None or threat[1] > FLEE_DISTANCE:
            return None
        angle = threat[0]
        if abs(angle) > 100:  # already facing away: keep going
            return ACTION["forward"]
        return ACTION["forward_right" if angle > 0 else "forward_left"]

    def _seek(self, state, kinds) -> Optional[int]:
        targets = [t for t in (bearing(state, k) for k in kinds) if t is not None]
        if not targets:
            if self.chase > 0:  # a close item left the view at the bottom of the screen: walk onto it
                self.chase -= 1
                return ACTION["forward"]
            return None
        angle, distance = min(targets, key=lambda t: t[1])
        self.chase = CHASE_STEPS if distance < 150 else 0
        if abs(angle) <= STEER_DEG:
            return ACTION["forward"]
        if abs(angle) > 60:  # far to the side: turn on the spot
            return ACTION["turn_left" if angle > 0 else "turn_right"]
        return ACTION["forward_left" if angle > 0 else "forward_right"]

    def _explore(self) -> int:
        if self.turn_steps > 0:
            self.turn_steps -= 1
            return ACTION["forward_left" if self.turn_left else "forward_right"]
        stuck = (len(self.positions) == STUCK_WINDOW
                 and math.dist(self.positions[0], self.positions[-1]) < STUCK_DISTANCE)
        if stuck or self.rng.random() < LOOK_AROUND_PROBABILITY:
            self.turn_left = bool(self.rng.random() < 0.5)
            self.turn_steps = int(self.rng.integers(*TURN_STEPS))
            self.positions.clear()
            return ACTION["turn_left" if self.turn_left else "turn_right"]
        return ACTION["forward"]

    # policy API -------------------------------------------------------------------
    def wanted(self, state) -> Tuple[str, ...]:
        p = self.profile
        kinds = list(p.seek)
        if "health" in p.seek_when_low and _get(state, "health") < p.low_health:
            kinds.append("health")
        if "bullets" in p.seek_when_low and _get(state, "ammo") < p.low_ammo:
            kinds.append("bullets")
        return tuple(kinds)

    def act(self, obs, info) -> int:
        state = info["state"]
        self.positions.append((_get(state, "x"), _get(state, "y")))
        del self.positions[:-STUCK_WINDOW]
        p = self.profile
        can_shoot = p.shoot_within > 0 and _get(state, "ammo") > 0
        for behaviour in ((lambda: self._shoot(state)) if can_shoot else (lambda: None),
                          (lambda: self._flee(state)) if p.flee else (lambda: None),
                          lambda: self._seek(state, self.wanted(state))):
            action = behaviour()
            if action is not None:
                return action
        return self._explore()


def make_expert(task: str, seed: int = 0) -> DoomExpert:
    return DoomExpert(task, seed)
