"""The paper's CARLA reward (appendix A), computed from the ego vehicle of a highway-env scene.

    R = R_speed + R_centering + R_angle - 1e-4 * collision_intensity

    R_speed     = v / v_min                                  for v <  v_min
                = 1                                          for v_min <= v <= v_max
                = 1 - (v - v_target) / (v_max - v_target)    for v >  v_max
    R_centering = max(1 - d / d_max, 0)
    R_angle     = max(1 - |r| / (r_max * pi / 180), 0)

with v_min 15, v_max 30, v_target 25, d_max 3, r_max 20 (degrees), as in the paper.

Units and readings (highway-env in place of CARLA):
- v is the ego's speed in m/s as highway-env gives it (`vehicle.speed`; negative when reversing,
  which the first piece turns into a negative reward);
- d is the ego's lateral offset from the centre of its lane, in metres;
- r is the ego's heading error with respect to the lane direction at its position, in radians;
- the paper's indicator functions overlap at v = v_min and v = v_max; here each speed falls in
  exactly one piece (v_min and v_max belong to the middle one). Just above v_max the paper's formula
  drops from 1 to about 0 and falls linearly below zero after that; that discontinuity is kept.

Collision intensity. CARLA's collision sensor reports the normal impulse of a contact (N s).
highway-env has no contact physics, so the impulse is taken as the one that would bring the two
bodies to a common velocity: `VEHICLE_MASS * |v_ego - v_other|` (kg m/s), with the relative
velocity measured on the simulation substep at which the crash happens (the other body's velocity
is zero for a static obstacle). A 10 m/s impact costs 1e-4 * 1500 * 10 = 1.5 reward; the larger
cost of a crash is that it ends the episode.
"""

import math

V_MIN = 15.0           # m/s
V_MAX = 30.0           # m/s
V_TARGET = 25.0        # m/s
D_MAX = 3.0            # m
R_MAX_DEG = 20.0       # degrees
COLLISION_WEIGHT = 1e-4
VEHICLE_MASS = 1500.0  # kg: a mid-size car; the "mass-like constant" of the collision impulse


def speed_term(v: float) -> float:
    if v < V_MIN:
        return v / V_MIN
    if v <= V_MAX:
        return 1.0
    return 1.0 - (v - V_TARGET) / (V_MAX - V_TARGET)


def centring_term(lateral_offset: float) -> float:
    return max(1.0 - abs(lateral_offset) / D_MAX, 0.0)


def angle_term(heading_error: float) -> float:
    return max(1.0 - abs(heading_error) / (R_MAX_DEG * math.pi / 180.0), 0.0)


def collision_intensity(relative_speed: float, mass: float = VEHICLE_MASS) -> float:
    """The impulse (kg m/s) of a crash at `relative_speed` m/s between the two bodies."""
    return mass * abs(relative_speed)


def reward_terms(speed: float, lateral_offset: float, heading_error: float,
                 intensity: float = 0.0) -> dict:
    """Each term of the reward (the collision term already weighted and negative)."""
    return {"speed": speed_term(speed), "centring": centring_term(lateral_offset),
            "angle": angle_term(heading_error), "collision": -COLLISION_WEIGHT * intensity}


def carla_reward(speed: float, lateral_offset: float, heading_error: float, intensity: float = 0.0) -> float:
    """The paper's CARLA reward for one step (see the module docstring for units)."""
    return float(sum(reward_terms(speed, lateral_offset, heading_error, intensity).values()))
