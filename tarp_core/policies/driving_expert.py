"""The driving suite's expert: highway-env's IDM/MOBIL driver steering the ego car.

Each agent step a shadow `IDMVehicle` is put at the ego's position, heading, speed and lane, and
asked what it would do: MOBIL lane changes and the lane-following steering controller along the
ego's route (the task's exit at the intersection; the track on the curvy road), and the IDM
acceleration behind the vehicle ahead. The shadow keeps its own target lane, route and lane-change
timer across steps, as a real IDM vehicle would. Its (acceleration, steering) is mapped into the
env's [-1, 1] action range.

At the intersection the shadow uses the IDM parameters IntersectionEnv gives its own traffic.
highway-env's traffic obeys right of way through `RegulatedRoad`, which stops only the
lower-priority ControlledVehicle of a conflicting pair; the ego is not one, so the expert applies
the rule to itself, more carefully than RegulatedRoad does:
- a conflict is a vehicle ahead of the ego whose footprint, driven along its route at its current
  speed, overlaps the ego's within `HORIZON` s. Moving footprints are `BOX_LENGTH` car lengths
  long (RegulatedRoad: 1.5), standing ones `STILL_LENGTH`. The ego is driven along its route
  accelerating to the speed limit at the IDM's comfortable rate and at half that rate, so a gap is
  accepted only if the ego can cross it from where and how fast it is now (RegulatedRoad assumes
  constant speeds: a car waiting at the line conflicts with nothing). Routes are continued from
  each car's current lane: highway-env drops a route's head half a car length before the lane
  ends, and its own predictions then start on the wrong lane;
- who gives way is RegulatedRoad.respect_priorities' rule applied to the priorities of the
  junction lanes the two routes take (RegulatedRoad compares the lanes the cars are on now, so on
  the access roads a left turn and the oncoming straight car look equal);
- the ego gives way to a conflicting vehicle with priority, unless a full brake would leave it in
  that vehicle's way anyway: then stopping would only block the other, and the ego drives on.
  Before the junction it gives way at the stop line: the IDM brakes for a standing car just past
  the line (so the ego rolls up to the line rather than stopping wherever it first sees the
  conflict, from where no gap would be long enough); in the junction, before it turns across the
  oncoming lane, it stops (targets speed 0);
- it stops for a standing vehicle (below `STANDING`) in its way, and a standing vehicle counts for
  nothing else: one with priority is often waiting for the ego (its IDM sees the ego in its lane),
  and giving way to it would deadlock the junction.
The IDM also brakes for whatever is ahead in the ego's lane. The ego never reverses: braking is
limited so that the speed reaches zero, not below, over the 0.2 s an action is held (highway-env's
traffic does reverse a little, and is rear-ended for it).

What the expert cannot undo is highway-env's traffic locking the junction by itself (two cars in
it, each the other's IDM front vehicle): the ego then waits until the time limit. That is its one
common failure, in dense traffic.

The expert reads the live simulator from `info["sim"]` (see tarp_core.envs.driving).
"""

from __future__ import annotations

import numpy as np
from highway_env import utils
from highway_env.road.regulation import RegulatedRoad
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.objects import Obstacle

from tarp_core.envs.driving import ACCELERATION_RANGE, STEERING_RANGE


HORIZON = 5.0     # s of predicted trajectories checked for conflicts (RegulatedRoad: 3)
TIME_STEP = 0.2   # s between predicted positions
BOX_LENGTH = 2.0  # moving footprints checked for overlap: this many car lengths long, one car wide
STILL_LENGTH = 1.2  # standing footprints: a car length and a margin (no timing to be unsure of)
STANDING = 1.0    # m/s: below this a vehicle counts as standing in the way
TIMES = np.arange(TIME_STEP, HORIZON + 1e-9, TIME_STEP)


class _Driver(IDMVehicle):
    """highway-env's IDM/MOBIL vehicle with default parameters, used as the ego's driver."""

    def path(self, acceleration: float, speed=None):
        """Positions (len(TIMES), 2) and headings along the route, from `speed` (default: the
        current speed) accelerating at `acceleration` up to the lane's speed limit, or braking
        (negative `acceleration`) to a standstill."""
        speed = max(self.speed if speed is None else speed, 0.0)
        if acceleration > 0:
            limit = max(self.lane.speed_limit, speed)
            ramp = min((limit - speed) / acceleration, HORIZON)  # s until the limit is reached
        else:
            ramp = min(speed / -acceleration, HORIZON) if acceleration < 0 else 0.0  # s until at rest
        t = np.minimum(TIMES, ramp)
        travel = speed * t + 0.5 * acceleration * t ** 2 + (TIMES - t) * (speed + acceleration * t)
        return _along_route(self, travel)


def _route_from_lane(vehicle) -> list:
    """The vehicle's route, starting with the lane it is on."""
    lane_index, route = vehicle.lane_index, list(getattr(vehicle, "route", None) or [])
    if route and route[0][:2] == lane_index[:2]:
        return [lane_index] + route[1:]
    if route and route[0][0] == lane_index[1]:
        return [lane_index] + route
    return [lane_index]


def _along_route(vehicle, travel: np.ndarray):
    """Positions (len(travel), 2) and headings `travel` metres further along the vehicle's route."""
    start = vehicle.lane.local_coordinates(vehicle.position)[0]
    route, network = _route_from_lane(vehicle), vehicle.road.network
    pairs = [network.position_heading_along_route(route, start + d, 0, vehicle.lane_index) for d in travel]
    positions, headings = zip(*pairs)
    return np.asarray(positions, float), np.asarray(headings, float)


def _junction_priority(vehicle) -> int:
    """The priority of the junction lane (inner node to inner node) on the vehicle's route, or of
    its lane once it is past the junction."""
    network = vehicle.road.network
    for index in _route_from_lane(vehicle):
        if index[0].startswith("ir"):
            lanes = network.graph[index[0]][index[1]]
            return lanes[index[2] if index[2] is not None and index[2] < len(lanes) else 0].priority
    return vehicle.lane.priority


def _ego_must_give_way(driver, other) -> bool:
    """RegulatedRoad.respect_priorities' rule on the junction lanes' priorities."""
    mine, theirs = _junction_priority(driver), _junction_priority(other)
    if mine != theirs:
        return mine < theirs
    return driver.front_distance_to(other) > other.front_distance_to(driver)  # the one behind yields


class _IntersectionDriver(_Driver):
    """The driver with the IDM parameters IntersectionEnv gives its own traffic (a short jam
    distance and brisk acceleration: the default 10 m gap and 3 m/s^2 leave the ego dawdling in the
    junction behind the car it follows)."""

    DISTANCE_WANTED = 7.0
    COMFORT_ACC_MAX = 6.0
    COMFORT_ACC_MIN = -3.0


def _trajectory(vehicle):
    """Along its route at constant speed."""
    return _along_route(vehicle, max(vehicle.speed, 0.0) * TIMES)


def _standing(position, heading):
    """A trajectory that stays where it is."""
    return (np.repeat(np.asarray(position, float)[None], len(TIMES), 0), np.full(len(TIMES), float(heading)),
            STILL_LENGTH)


def _overlap(a, b, vehicle_a, vehicle_b) -> bool:
    """Whether two trajectories' footprints overlap at some common time (a trajectory is
    (positions, headings) or, standing, (positions, headings, length in car lengths))."""
    (pa, ha, *fa), (pb, hb, *fb) = a, b
    la, lb = (fa or [BOX_LENGTH])[0] * vehicle_a.LENGTH, (fb or [BOX_LENGTH])[0] * vehicle_b.LENGTH
    reach = (np.hypot(la, vehicle_a.WIDTH) + np.hypot(lb, vehicle_b.WIDTH)) / 2
    for t in np.flatnonzero(np.linalg.norm(pa - pb, axis=1) < reach):
        if utils.rotated_rectangles_intersect((pa[t], la, vehicle_a.WIDTH, ha[t]),
                                              (pb[t], lb, vehicle_b.WIDTH, hb[t])):
            return True
    return False


def _to_unit(value: float, bounds) -> float:
    low, high = bounds
    return float(np.clip(2.0 * (value - low) / (high - low) - 1.0, -1.0, 1.0))


class DrivingExpert:
    """Policy: `act(obs, info)` -> [acceleration, steering] in [-1, 1]."""

    def __init__(self, task: str):
        self.task = task
        self.name = f"expert:driving-{task}"
        self._road = None
        self._driver = None

    def reset(self, seed=None):
        self._road = None  # a new episode: the driver is rebuilt on the first act

    def _start(self, sim) -> None:
        ego = sim.vehicle
        self._road = sim.road
        driver = _IntersectionDriver if isinstance(sim.road, RegulatedRoad) else _Driver
        self._driver = driver(sim.road, ego.position.copy(), heading=ego.heading, speed=ego.speed,
                               target_lane_index=ego.lane_index, target_speed=ego.lane.speed_limit,
                               route=list(ego.route) if ego.route else None)

    def _sync(self, sim) -> _Driver:
        ego, driver = sim.vehicle, self._driver
        driver.position = ego.position.copy()
        driver.heading, driver.speed = float(ego.heading), float(ego.speed)
        driver.lane_index, driver.lane = ego.lane_index, ego.lane
        driver.crashed = ego.crashed
        driver.timer += 1.0 / sim.config["policy_frequency"]
        return driver

    @staticmethod
    def must_yield(sim, driver):
        """Why the ego should stop now: "priority" (it must give way), "standing" (a vehicle stands
        in its way), or None."""
        speed_limit = driver.lane.speed_limit
        paths = [driver.path(driver.COMFORT_ACC_MAX), driver.path(driver.COMFORT_ACC_MAX / 2)]
        rest_positions, rest_headings = driver.path(ACCELERATION_RANGE[0])  # a full brake
        stopped = _standing(rest_positions[-1], rest_headings[-1])  # where it would leave the ego
        reach = (speed_limit + 10.0) * HORIZON + 2 * BOX_LENGTH * driver.LENGTH
        reason = None
        for other in sim.road.vehicles:
            if other is sim.vehicle or driver.front_distance_to(other) <= 0:
                continue  # behind or beside the ego: stopping would not help
            if np.linalg.norm(other.position - driver.position) > reach:
                continue
            if other.speed < STANDING:  # where it stands now, not where its route would take it
                theirs = _standing(other.position, other.heading)
                if any(_overlap(path, theirs, driver, other) for path in paths):
                    return "standing"
                continue
            if not _ego_must_give_way(driver, other):
                continue  # the ego has the right of way
            theirs = _trajectory(other)
            if (any(_overlap(path, theirs, driver, other) for path in paths)
                    and not _overlap(stopped, theirs, driver, other)):
                reason = "priority"
        return reason

    @staticmethod
    def stop_line_acceleration(driver):
        """The IDM acceleration towards a standing car just past the end of the access lane, or
        None once the ego's front is past the line."""
        lane = driver.lane
        s = lane.local_coordinates(driver.position)[0]
        if driver.lane_index[0].startswith("ir") or s + driver.LENGTH / 2 > lane.length:
            return None
        line = Obstacle(driver.road, lane.position(lane.length + driver.LENGTH / 2, 0), lane.heading_at(lane.length))
        return driver.acceleration(ego_vehicle=driver, front_vehicle=line)

    def act(self, obs, info):
        sim = info["sim"]
        if sim.road is not self._road or self._driver is None:
            self._start(sim)
        driver = self._sync(sim)
        speed_limit = driver.lane.speed_limit
        reason = self.must_yield(sim, driver) if isinstance(sim.road, RegulatedRoad) else None
        line = self.stop_line_acceleration(driver) if reason == "priority" else None
        yielding = reason is not None and line is None  # stop where it is
        driver.target_speed = 0.0 if yielding else speed_limit
        vehicles = sim.road.vehicles
        index = vehicles.index(sim.vehicle)
        vehicles[index] = driver  # the driver stands in for the ego: neighbours are found around it
        try:
            driver.act()
        finally:
            vehicles[index] = sim.vehicle
        hold = 1.0 / sim.config["policy_frequency"]
        acceleration = driver.action["acceleration"]
        if line is not None:
            acceleration = min(acceleration, line)
        if yielding:  # the IDM at target speed 0 accelerates a standing car (0 / 0 speed ratio): stop
            acceleration = min(acceleration, 0.0)
        acceleration = max(acceleration, -max(driver.speed, 0.0) / hold)  # never reverse
        return np.array([_to_unit(acceleration, ACCELERATION_RANGE),
                         _to_unit(driver.action["steering"], STEERING_RANGE)], np.float32)
