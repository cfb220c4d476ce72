"""The driving suite's expert: highway-env's IDM/MOBIL driver steering the ego car.

Each agent step a shadow `IDMVehicle` is put at the ego's position, heading, speed and lane, and
asked what it would do: MOBIL lane changes and the lane-following steering controller along the
ego's route (the task's exit at the intersection; the track on the curvy road), and the IDM
acceleration behind the vehicle ahead. The shadow keeps its own target lane, route and lane-change
timer across steps, as a real IDM vehicle would. Its (acceleration, steering) is mapped into the
env's [-1, 1] action range.

At the intersection highway-env's traffic obeys right of way through `RegulatedRoad`, which stops
only the lower-priority ControlledVehicle of a conflicting pair; the ego is not one, so the expert
applies the same rule to itself: if its route conflicts within 3 s with a vehicle that has
priority over it (RegulatedRoad.is_conflict_possible / respect_priorities), it targets speed 0,
otherwise the lane's speed limit.

The expert reads the live simulator from `info["sim"]` (see tarp_core.envs.driving).
"""

from __future__ import annotations

import numpy as np
from highway_env.road.regulation import RegulatedRoad
from highway_env.vehicle.behavior import IDMVehicle

from tarp_core.envs.driving import ACCELERATION_RANGE, STEERING_RANGE


class _Driver(IDMVehicle):
    """highway-env's IDM/MOBIL vehicle with default parameters, used as the ego's driver."""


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
        self._driver = _Driver(sim.road, ego.position.copy(), heading=ego.heading, speed=ego.speed,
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
    def must_yield(sim, driver) -> bool:
        """Whether RegulatedRoad's right-of-way rule stops the ego now."""
        ego = sim.vehicle
        for other in sim.road.vehicles:
            if other is ego:
                continue
            if (RegulatedRoad.is_conflict_possible(driver, other)
                    and RegulatedRoad.respect_priorities(driver, other) is driver):
                return True
        return False

    def act(self, obs, info):
        sim = info["sim"]
        if sim.road is not self._road or self._driver is None:
            self._start(sim)
        driver = self._sync(sim)
        speed_limit = driver.lane.speed_limit
        yielding = isinstance(sim.road, RegulatedRoad) and self.must_yield(sim, driver)
        driver.target_speed = 0.0 if yielding else speed_limit
        vehicles = sim.road.vehicles
        index = vehicles.index(sim.vehicle)
        vehicles[index] = driver  # the driver stands in for the ego: neighbours are found around it
        try:
            driver.act()
        finally:
            vehicles[index] = sim.vehicle
        return np.array([_to_unit(driver.action["acceleration"], ACCELERATION_RANGE),
                         _to_unit(driver.action["steering"], STEERING_RANGE)], np.float32)
