"""The `driving` suite: highway-env 1.12.1 in place of the paper's CARLA town.

Pretrain tasks happen at highway-env's four-way intersection; the ego car comes from the south
and must cross it (`straight`), turn right (`right_turn`) or turn left (`left_turn`) and drive 25 m
down the exit road. The target task, `curvy_road`, is long-range point-to-point driving on
highway-env's racetrack, a road layout the pretraining data never shows: from the start straight,
280 m along the track through all its bends. Actions are continuous: [acceleration, steering] in
[-1, 1], mapped to +-5 m/s^2 and +-45 degrees of steering (highway-env's ContinuousAction).

Time: highway-env simulates at 15 Hz and the agent acts at 5 Hz (three substeps per action,
highway-env's racetrack setting). intersection-v1's default 1 Hz policy is far too coarse for
steering and costs 15 substeps per action; at 5 Hz the IDM's steering stays stable with each action
held for 0.2 s. Measured with distractors at 128x128 on an idle 2-core machine (one process,
benchmarks/driving_speed.py): 220-370 agent steps/s at the intersection, about 800 on the curvy
road; the simulation, not the drawing, is most of the cost.

Rewards are the paper's CARLA reward (`driving_reward`). An episode ends (terminated) when the ego
crashes, leaves the road, or reaches an exit of the intersection / the goal on the curvy road; it is
truncated at the time limit. `info["success"]` is 1.0 on the last step of an episode that reached
the task's goal without a collision, 0.0 otherwise.

Task-irrelevant detail, drawn fresh each episode from the env's seeded generator: the distractor
video in the off-road area (`driving_render` draws the road grey over a key-coloured background),
a random colour for every other vehicle, and a traffic density (sparse, medium or dense).

`info["state"]` (float32, `STATE_DIM`): ego x, y [m], cos and sin of its heading, speed [m/s],
lateral offset from its lane centre [m], heading error to the lane [rad], progress to the goal
(0 at the start, 1 at the goal); then, for the `NEIGHBOURS` nearest other vehicles within
`NEIGHBOUR_RANGE` m (nearest first, zero-padded): presence, relative x, y [m] and relative
velocity x, y [m/s]. `info["sim"]` is the live highway-env simulator, read by the IDM/MOBIL expert
(`tarp_core.policies.driving_expert`); it is a reference, never stored.
"""

from __future__ import annotations

import os

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
from highway_env.envs.common.abstract import AbstractEnv  # noqa: E402
from highway_env.envs.common.action import ContinuousAction  # noqa: E402
from highway_env.envs.common.observation import ObservationType  # noqa: E402
from highway_env.envs.intersection_env import IntersectionEnv  # noqa: E402
from highway_env.envs.racetrack_env import RacetrackEnv  # noqa: E402
from highway_env.road.lane import CircularLane, StraightLane  # noqa: E402
from highway_env.vehicle.behavior import IDMVehicle  # noqa: E402
from highway_env.vehicle.kinematics import Vehicle  # noqa: E402

from tarp_core.envs.distractors import KEY_COLOUR  # noqa: E402
from tarp_core.envs.driving_render import EGO_COLOUR, OFFROAD_COLOUR, ROAD_GREY, TopDownView  # noqa: E402
from tarp_core.envs.driving_reward import carla_reward, collision_intensity, reward_terms  # noqa: E402
from tarp_core.envs.pixels import PixelObservation, observe  # noqa: E402
from tarp_core.envs.suite import Suite  # noqa: E402

SIMULATION_FREQUENCY = 15  # Hz
POLICY_FREQUENCY = 5       # Hz: agent steps per simulated second
ACCELERATION_RANGE = (-5.0, 5.0)             # m/s^2, highway-env's ContinuousAction default
STEERING_RANGE = (-np.pi / 4, np.pi / 4)     # rad, highway-env's ContinuousAction default

# The ego enters from the south (node o0); the exit node of each manoeuvre.
INTERSECTION_EXITS = {"straight": "o2", "right_turn": "o3", "left_turn": "o1"}
INTERSECTION_DURATION = 30.0   # s (150 agent steps); the expert needs 8 s, more when it waits
EXIT_DISTANCE = 25.0           # m down the exit road: highway-env's has_arrived
CURVY_GOAL_DISTANCE = 280.0    # m along the racetrack (its lap is 348 m)
CURVY_DURATION = 45.0          # s (225 agent steps); the expert needs about 30 s
TASKS = tuple(INTERSECTION_EXITS) + ("curvy_road",)

# Traffic densities, one drawn per episode: intersection (initial vehicles, probability that a car
# enters per simulated second), curvy road (upper bound of the number of other cars placed on the
# track). highway-env's intersection traffic locks the junction by itself now and then (cars that
# entered it waiting on each other), the more often the denser it is: at its default, 10 cars and
# 0.6 per second, in about one episode in five; "dense" stays well below that.
DENSITIES = ("sparse", "medium", "dense")
INTERSECTION_TRAFFIC = {"sparse": (3, 0.15), "medium": (5, 0.25), "dense": (8, 0.35)}
CURVY_TRAFFIC = {"sparse": 2, "medium": 4, "dense": 7}

NEIGHBOURS = 4
NEIGHBOUR_RANGE = 60.0  # m
STATE_DIM = 8 + 5 * NEIGHBOURS


# -- pieces of the simulator ---------------------------------------------------------------------

class IntersectionTraffic(IDMVehicle):
    """The intersection's traffic. IntersectionEnv tunes its traffic class's attributes
    (DISTANCE_WANTED, COMFORT_ACC_*) in place; a class of its own keeps that from leaking into
    IDMVehicle, which the curvy road's traffic uses."""


class EgoVehicle(Vehicle):
    """The ego car: highway-env's kinematic bicycle, driven by the agent's actions.

    RegulatedRoad predicts every pair of vehicles' trajectories to decide who yields. For its own
    traffic it predicts along the planned route (ControlledVehicle), so drivers know each other's
    turns; the ego's task route is known too, so while the ego is on that route it is predicted
    the same way (the traffic reads the ego's turn as if it were signalled). Off its route, the
    ego is predicted with constant steering, as highway-env's Vehicle does, but integrated on
    local variables instead of deep-copying the vehicle and with it the whole road (5 ms a call).
    """

    route = None

    def predict_trajectory_constant_speed(self, times):
        if self.route:
            for k, index in enumerate(self.route):
                if index[:2] == self.lane_index[:2]:
                    s = self.lane.local_coordinates(self.position)[0]
                    route = [self.lane_index] + list(self.route[k + 1:])
                    pairs = [self.road.network.position_heading_along_route(route, s + self.speed * t, 0,
                                                                            self.lane_index) for t in times]
                    return tuple(zip(*pairs))
        return self._predict_constant_steering(times)

    def _predict_constant_steering(self, times):
        position, heading, speed = self.position.copy(), float(self.heading), float(self.speed)
        crashed, impact = self.crashed, self.impact
        steering = float(self.action["steering"])
        positions, headings, previous = [], [], 0.0
        for t in times:
            dt = float(t) - previous
            previous = float(t)
            delta = 0.0 if crashed else steering
            acceleration = -speed if crashed else 0.0
            if speed > self.MAX_SPEED:
                acceleration = min(acceleration, self.MAX_SPEED - speed)
            elif speed < self.MIN_SPEED:
                acceleration = max(acceleration, self.MIN_SPEED - speed)
            beta = np.arctan(0.5 * np.tan(delta))
            position = position + speed * np.array([np.cos(heading + beta), np.sin(heading + beta)]) * dt
            if impact is not None:
                position, crashed, impact = position + impact, True, None
            heading += speed * np.sin(beta) / (self.LENGTH / 2) * dt
            speed += acceleration * dt
            positions.append(position.copy())
            headings.append(heading)
        return positions, headings


class LaneLocator:
    """RoadNetwork.get_closest_lane_index for networks of straight and circular lanes, computed for
    all lanes at once in numpy. highway-env calls it for every vehicle on every simulation substep
    (a Python loop over the lanes: a third of the intersection's simulation time); the distances
    are the same formulas (AbstractLane.distance_with_heading), so the same lane is chosen."""

    def __init__(self, network):
        self.indexes, straight, circular = [], [], []
        for _from, tos in network.graph.items():
            for _to, lanes in tos.items():
                for _id, lane in enumerate(lanes):
                    k = len(self.indexes)
                    self.indexes.append((_from, _to, _id))
                    if isinstance(lane, StraightLane):
                        straight.append((k, lane))
                    elif isinstance(lane, CircularLane):
                        circular.append((k, lane))
                    else:
                        raise TypeError(f"LaneLocator handles straight and circular lanes, not {type(lane).__name__}")
        self.n = len(self.indexes)
        self.s_rows = np.array([k for k, _ in straight], int)
        self.s_start = np.array([lane.start for _, lane in straight], float).reshape(-1, 2)
        self.s_dir = np.array([lane.direction for _, lane in straight], float).reshape(-1, 2)
        self.s_lat = np.array([lane.direction_lateral for _, lane in straight], float).reshape(-1, 2)
        self.s_heading = np.array([lane.heading for _, lane in straight], float)
        self.c_rows = np.array([k for k, _ in circular], int)
        self.c_centre = np.array([lane.center for _, lane in circular], float).reshape(-1, 2)
        self.c_radius = np.array([lane.radius for _, lane in circular], float)
        self.c_phase = np.array([lane.start_phase for _, lane in circular], float)
        self.c_sign = np.array([lane.direction for _, lane in circular], float)
        self.length = np.empty(self.n)
        for k, lane in straight + circular:
            self.length[k] = lane.length

    @staticmethod
    def _wrap(x):
        return ((x + np.pi) % (2 * np.pi)) - np.pi

    def distances(self, position, heading=None) -> np.ndarray:
        position = np.asarray(position, float)
        s, r, lane_heading = np.empty(self.n), np.empty(self.n), np.empty(self.n)
        delta = position - self.s_start
        s[self.s_rows] = (delta * self.s_dir).sum(1)
        r[self.s_rows] = (delta * self.s_lat).sum(1)
        lane_heading[self.s_rows] = self.s_heading
        delta = position - self.c_centre
        phi = self.c_phase + self._wrap(np.arctan2(delta[:, 1], delta[:, 0]) - self.c_phase)
        longitudinal = self.c_sign * (phi - self.c_phase) * self.c_radius
        s[self.c_rows] = longitudinal
        r[self.c_rows] = self.c_sign * (self.c_radius - np.hypot(delta[:, 0], delta[:, 1]))
        lane_heading[self.c_rows] = (self.c_sign * longitudinal / self.c_radius + self.c_phase
                                     + np.pi / 2 * self.c_sign)
        distance = np.abs(r) + np.maximum(s - self.length, 0) + np.maximum(-s, 0)
        if heading is not None:
            distance = distance + np.abs(self._wrap(heading - lane_heading))
        return distance

    def __call__(self, position, heading=None):
        return self.indexes[int(np.argmin(self.distances(position, heading)))]


class _EgoAction(ContinuousAction):
    @property
    def vehicle_class(self):
        return EgoVehicle


class _NoObservation(ObservationType):
    """highway-env's observation is not used (tarp draws its own pixels and state); its Kinematics
    observation builds a pandas frame every step."""

    _EMPTY = np.zeros(0, np.float32)

    def space(self):
        return gym.spaces.Box(0.0, 0.0, (0,), np.float32)

    def observe(self):
        return self._EMPTY


class RouteTracker:
    """Distance travelled along an ordered list of lanes, following the car from lane to lane."""

    def __init__(self, lanes):
        self.lanes = list(lanes)
        self.offsets = np.concatenate([[0.0], np.cumsum([lane.length for lane in self.lanes])])
        self.index = 0

    def along(self, position) -> float:
        best = None
        for k in range(max(0, self.index - 1), min(len(self.lanes), self.index + 2)):
            lane = self.lanes[k]
            s, lat = lane.local_coordinates(position)
            distance = abs(lat) + max(s - lane.length, 0.0) + max(-s, 0.0)
            if best is None or distance < best[0]:
                best = (distance, k, min(max(s, 0.0), lane.length))
        _, self.index, s = best
        return float(self.offsets[self.index] + s)


def _common_config(duration: float) -> dict:
    return {
        "action": {"type": "ContinuousAction", "longitudinal": True, "lateral": True,
                   "acceleration_range": ACCELERATION_RANGE, "steering_range": STEERING_RANGE},
        "simulation_frequency": SIMULATION_FREQUENCY, "policy_frequency": POLICY_FREQUENCY,
        "duration": duration, "offscreen_rendering": True,
    }


class _Scenario:
    """What tarp changes in a highway-env env (mixed in before it): continuous ego control with a
    cheap trajectory prediction, no highway-env observation, the CARLA reward with a measured
    collision intensity, and tarp's termination and success."""

    layout = ""
    collision_intensity = 0.0
    _crash_seen = False
    tracker = None
    start_along = goal_along = 0.0

    def _make_road(self) -> None:
        super()._make_road()
        self.road.network.get_closest_lane_index = LaneLocator(self.road.network)

    def define_spaces(self) -> None:
        config = {k: v for k, v in self.config["action"].items() if k != "type"}
        self.observation_type = _NoObservation(self)
        self.action_type = _EgoAction(self, **config)
        self.observation_space = self.observation_type.space()
        self.action_space = self.action_type.space()

    def _simulate(self, action=None) -> None:
        """AbstractEnv._simulate without the viewer, noting the crash's relative speed when it happens."""
        self.collision_intensity = 0.0
        substeps = int(self.config["simulation_frequency"] // self.config["policy_frequency"])
        for frame in range(substeps):
            if frame == 0 and action is not None:
                self.action_type.act(action)
            self.road.act()
            self.road.step(1 / self.config["simulation_frequency"])
            self.steps += 1
            if self.vehicle.crashed and not self._crash_seen:
                self._crash_seen = True
                self.collision_intensity += collision_intensity(self._impact_speed())
        self.enable_auto_render = False

    def _impact_speed(self) -> float:
        ego = self.vehicle
        others = [v for v in list(self.road.vehicles) + list(self.road.objects) if v is not ego and v.crashed]
        if not others:
            return float(ego.speed)
        other = min(others, key=lambda v: np.linalg.norm(v.position - ego.position))
        return float(np.linalg.norm(ego.velocity - getattr(other, "velocity", np.zeros(2))))

    def ego_lane_coordinates(self):
        """(lateral offset [m], heading error [rad]) of the ego with respect to its current lane."""
        ego = self.vehicle
        s, lateral = ego.lane.local_coordinates(ego.position)
        return float(lateral), float(ego.lane.local_angle(ego.heading, s))

    def _rewards(self, action) -> dict:
        lateral, angle = self.ego_lane_coordinates()
        return reward_terms(self.vehicle.speed, lateral, angle, self.collision_intensity)

    def _reward(self, action) -> float:
        lateral, angle = self.ego_lane_coordinates()
        return carla_reward(self.vehicle.speed, lateral, angle, self.collision_intensity)

    def _is_terminated(self) -> bool:
        return bool(self.vehicle.crashed or not self.vehicle.on_road or self.finished())

    def _is_truncated(self) -> bool:
        return self.time >= self.config["duration"]

    def _info(self, obs, action=None) -> dict:
        return {}

    def _start_route(self, lanes) -> None:
        self._crash_seen = False
        self.collision_intensity = 0.0
        self.tracker = RouteTracker(lanes)
        self.start_along = self.tracker.along(self.vehicle.position)

    def progress(self) -> float:
        along = self.tracker.along(self.vehicle.position)
        return float((along - self.start_along) / max(self.goal_along - self.start_along, 1e-6))

    def finished(self) -> bool:
        """The episode's end point is reached (whether or not it is the task's goal)."""
        raise NotImplementedError

    def succeeded(self) -> bool:
        raise NotImplementedError


class IntersectionScenario(_Scenario, IntersectionEnv):
    layout = "intersection"

    @classmethod
    def default_config(cls) -> dict:
        config = super().default_config()
        config.update(_common_config(INTERSECTION_DURATION))
        config.update({"destination": "o2", "other_vehicles_type": f"{__name__}.IntersectionTraffic",
                       "initial_vehicle_count": 6, "spawn_probability": 0.3})
        return config

    def _reset(self) -> None:
        super()._reset()
        destination = self.config["destination"]
        path = self.road.network.shortest_path("o0", destination)  # o0, ir0, il<k>, o<k>
        route = [(a, b, 0) for a, b in zip(path[:-1], path[1:])]
        self.vehicle.route = [route[0]] + [(a, b, None) for a, b, _ in route[1:]]
        self._start_route([self.road.network.get_lane(index) for index in route])
        self.goal_along = float(self.tracker.offsets[-2] + EXIT_DISTANCE)

    def step(self, action):
        """IntersectionEnv.step with its spawn probability read per simulated second: highway-env
        draws one spawn per agent step, which at 5 Hz would be five times its 1 Hz traffic."""
        result = AbstractEnv.step(self, action)
        self._clear_vehicles()
        per_step = 1.0 - (1.0 - self.config["spawn_probability"]) ** (1.0 / self.config["policy_frequency"])
        self._spawn_vehicle(spawn_probability=per_step)
        return result

    def finished(self) -> bool:
        return bool(self.has_arrived(self.vehicle, EXIT_DISTANCE))

    def succeeded(self) -> bool:
        ego = self.vehicle
        return bool(self.finished() and ego.lane_index[1] == self.config["destination"] and not ego.crashed)


class CurvyRoadScenario(_Scenario, RacetrackEnv):
    layout = "racetrack"

    @classmethod
    def default_config(cls) -> dict:
        config = super().default_config()
        config.update(_common_config(CURVY_DURATION))
        config.update({"other_vehicles": CURVY_TRAFFIC["medium"]})
        return config

    def _reset(self) -> None:
        super()._reset()
        network, node, lanes = self.road.network, "a", []
        while not lanes or node != "a":  # the loop a -> b -> ... -> i -> a, lane 0
            nxt = next(iter(network.graph[node]))
            lanes.append(network.get_lane((node, nxt, 0)))
            node = nxt
        self._start_route(lanes + lanes[:2])  # the goal lies within one lap of any start
        self.goal_along = self.start_along + CURVY_GOAL_DISTANCE
        self.vehicle.route = None

    def finished(self) -> bool:
        return bool(self.tracker.along(self.vehicle.position) >= self.goal_along)

    def succeeded(self) -> bool:
        return bool(self.finished() and not self.vehicle.crashed)


# -- the gymnasium env -------------------------------------------------------------------------------

def _random_colours(rng: np.random.Generator, n: int) -> list:
    """`n` vehicle colours: channels in [16, 240] (never the key colour), clearly apart from the
    road grey and from the ego's green so that every car stands out and the ego stays unique."""
    colours = []
    while len(colours) < n:
        c = rng.integers(16, 241, 3)
        if np.abs(c - ROAD_GREY).sum() > 90 and np.abs(c - EGO_COLOUR).sum() > 150:
            colours.append(tuple(int(x) for x in c))
    return colours


class DrivingEnv(gym.Env):
    """Gymnasium view of one driving task: pixels (or state), frame stacking, distractors."""

    metadata = {"render_modes": []}

    def __init__(self, task, seed=0, image_size=128, frame_stack=3, action_repeat=1, distractors="images",
                 observation="pixels", split="train"):
        if observation not in ("pixels", "state"):
            raise ValueError(f"observation must be 'pixels' or 'state', not {observation!r}")
        if task not in TASKS:
            raise ValueError(f"unknown driving task {task!r}; accepted: {', '.join(TASKS)}")
        self.task = task
        self.observation_kind = observation
        self.image_size, self.frame_stack, self.action_repeat = int(image_size), int(frame_stack), int(action_repeat)
        self._seed_generators(seed)
        if task == "curvy_road":
            self._sim = CurvyRoadScenario()
        else:
            self._sim = IntersectionScenario(config={"destination": INTERSECTION_EXITS[task]})
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.state_dim = STATE_DIM
        if observation == "state":
            self.observation_space = gym.spaces.Box(-np.inf, np.inf, (STATE_DIM,), np.float32)
            self.pixels = None
            self.distractors = None
        else:
            self.pixels = PixelObservation(self._render_scene, image_size, frame_stack, channels=3,
                                           distractors=distractors, split=split)
            self.observation_space = self.pixels.observation_space
            self.distractors = self.pixels.distractors
            self._view = TopDownView(image_size, KEY_COLOUR if self.pixels.keyed else OFFROAD_COLOUR)
        self._background_id = -1
        self._colours = {}
        self._colour_rng = None
        self.density = DENSITIES[1]

    # scene -----------------------------------------------------------------------------------
    @property
    def sim(self):
        """The highway-env simulator (its unwrapped env)."""
        return self._sim

    def _colour_new_vehicles(self) -> None:
        """Give each vehicle that entered the scene its colour (keyed by id; the entry keeps the
        vehicle alive, so an id is never reused within the episode)."""
        ego = self._sim.vehicle
        for v in self._sim.road.vehicles:
            if id(v) not in self._colours:
                self._colours[id(v)] = (v, EGO_COLOUR if v is ego else _random_colours(self._colour_rng, 1)[0])

    def vehicle_colours(self) -> list:
        """[(vehicle, colour)] of the vehicles on the road now, the ego first."""
        vehicles = sorted(self._sim.road.vehicles, key=lambda v: v is not self._sim.vehicle)
        return [(v, self._colours[id(v)][1]) for v in vehicles]

    def _configure_traffic(self) -> None:
        self.density = DENSITIES[int(self._rng.integers(len(DENSITIES)))]
        if self.task == "curvy_road":
            self._sim.configure({"other_vehicles": CURVY_TRAFFIC[self.density]})
        else:
            count, probability = INTERSECTION_TRAFFIC[self.density]
            self._sim.configure({"initial_vehicle_count": count, "spawn_probability": probability})

    # observation -------------------------------------------------------------------------------
    def state(self) -> np.ndarray:
        sim = self._sim
        ego = sim.vehicle
        lateral, angle = sim.ego_lane_coordinates()
        head = [ego.position[0], ego.position[1], np.cos(ego.heading), np.sin(ego.heading), ego.speed,
                lateral, angle, sim.progress()]
        others = []
        for v in sim.road.vehicles:
            if v is ego:
                continue
            delta = v.position - ego.position
            distance = float(np.hypot(*delta))
            if distance <= NEIGHBOUR_RANGE:
                others.append((distance, [1.0, delta[0], delta[1], *(v.velocity - ego.velocity)]))
        others.sort(key=lambda item: item[0])
        rows = [row for _, row in others[:NEIGHBOURS]]
        rows += [[0.0] * 5] * (NEIGHBOURS - len(rows))
        return np.asarray(head + [x for row in rows for x in row], np.float32)

    def render_frame(self) -> np.ndarray:
        """The current (H, W, 3) uint8 frame with the distractor composited."""
        return self.pixels.frame()

    def _render_scene(self) -> np.ndarray:
        sim = self._sim
        vehicles = list(sim.road.vehicles)
        colours = [self._colours[id(v)][1] for v in vehicles]
        ego = sim.vehicle
        order = [i for i, v in enumerate(vehicles) if v is not ego] + [vehicles.index(ego)]  # ego on top
        return self._view.render(sim.layout, sim.road.network, ego.position,
                                 [vehicles[i] for i in order], [colours[i] for i in order])

    def _observe(self, first: bool, done: bool):
        info = {"state": self.state(), "background_id": self._background_id,
                "success": float(done and self._sim.succeeded()), "density": self.density, "sim": self._sim}
        return observe(self.pixels, info["state"], info, first)

    # gymnasium API -----------------------------------------------------------------------------
    def _seed_generators(self, seed) -> None:
        """One generator for the scene (simulator seed, traffic density, colours), one for the
        distractor, so that the scene of a seed is the same with every distractor spec."""
        scene, video = np.random.SeedSequence(int(seed)).spawn(2)
        self._rng, self._video_rng = np.random.default_rng(scene), np.random.default_rng(video)

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            self._seed_generators(seed)
        if self.pixels is not None:
            self._background_id = self.pixels.reset(self._video_rng, seeded=seed is not None)
        self._configure_traffic()
        self._colour_rng = np.random.default_rng(self._rng.integers(2**32))
        self._colours = {}
        self._sim.reset(seed=int(self._rng.integers(2**31)))
        self._colour_new_vehicles()
        return self._observe(first=True, done=False)

    def step(self, action):
        action = np.clip(np.asarray(action, np.float32).reshape(2), -1.0, 1.0)
        reward, terminated, truncated = 0.0, False, False
        for _ in range(self.action_repeat):
            _, r, terminated, truncated, _ = self._sim.step(action)
            reward += r
            self._colour_new_vehicles()
            if terminated or truncated:
                break
        obs, info = self._observe(first=False, done=terminated or truncated)
        return obs, float(reward), bool(terminated), bool(truncated and not terminated), info

    def close(self):
        self._sim.close()


def make_env(task, seed=0, image_size=128, frame_stack=3, action_repeat=1, distractors="images",
             observation="pixels", split="train"):
    return DrivingEnv(task, seed=seed, image_size=image_size, frame_stack=frame_stack,
                      action_repeat=action_repeat, distractors=distractors, observation=observation, split=split)


SUITE = Suite(name="driving", pretrain_tasks=("straight", "right_turn", "left_turn"), target_tasks=("curvy_road",),
              image_size=128, frame_stack=3, action_repeat=1, channels=3, make_env=make_env)
