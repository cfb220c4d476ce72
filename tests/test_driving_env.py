"""The driving suite (highway-env in place of CARLA): observations, the off-road key, per-episode
detail, the state vector, the reward wiring, the IDM expert and determinism."""

import numpy as np
import pytest

from tarp_core.envs import get_suite, make
from tarp_core.envs.distractors import key_mask
from tarp_core.envs.driving import (CURVY_GOAL_DISTANCE, INTERSECTION_TRAFFIC, STATE_DIM, CurvyRoadScenario,
                                    DrivingEnv)
from tarp_core.envs.driving_render import EGO_COLOUR, OFFROAD_COLOUR, ROAD_GREY
from tarp_core.envs.driving_reward import carla_reward, collision_intensity
from tarp_core.errors import BadInput
from tarp_core.policies import get_expert

SUITE = get_suite("driving")


def _expert_steps(env, steps, seed=0, task=None):
    """(observations, rewards, infos, done) of up to `steps` expert steps from a seeded reset."""
    expert = get_expert("driving", task or env.task)
    obs, info = env.reset(seed=seed)
    expert.reset(seed)
    observations, rewards, infos = [obs], [], [info]
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(expert.act(obs, info))
        observations.append(obs), rewards.append(reward), infos.append(info)
        if terminated or truncated:
            return observations, rewards, infos, True
    return observations, rewards, infos, False


def test_suite_lists_the_papers_tasks_and_refuses_others():
    assert SUITE.pretrain_tasks == ("straight", "right_turn", "left_turn")
    assert SUITE.target_tasks == ("curvy_road",)
    assert (SUITE.image_size, SUITE.frame_stack, SUITE.action_repeat, SUITE.channels) == (128, 3, 1, 3)
    with pytest.raises(BadInput, match="accepted: straight, right_turn, left_turn, curvy_road"):
        make("driving", "roundabout")


def test_pixels_are_stacked_uint8_and_info_carries_state():
    env = make("driving", "straight", seed=0, distractors="noise")
    assert env.action_space.shape == (2,) and env.action_space.low.min() == -1 and env.action_space.high.max() == 1
    observations, _, infos, _ = _expert_steps(env, 3, seed=4)  # seed 4: a car within range
    for obs, info in zip(observations, infos):
        assert obs.shape == (9, 128, 128) and obs.dtype == np.uint8
        assert info["state"].shape == (STATE_DIM,) and info["state"].dtype == np.float32
        assert info["frame"].shape == (3, 128, 128) and np.array_equal(obs[-3:], info["frame"])
        assert info["background_id"] >= 0 and info["success"] == 0.0
    assert np.array_equal(observations[0][:3], observations[0][6:])  # the first stack repeats one frame
    assert np.array_equal(observations[3][3:6], observations[2][6:])  # oldest frame first
    ego = env.sim.vehicle
    state = infos[-1]["state"]
    assert state[:2] == pytest.approx(ego.position, abs=1e-4)
    assert state[2:5] == pytest.approx([np.cos(ego.heading), np.sin(ego.heading), ego.speed], abs=1e-4)
    others = sorted(((np.linalg.norm(v.position - ego.position), v) for v in env.sim.road.vehicles if v is not ego),
                    key=lambda pair: pair[0])
    near = [v for d, v in others if d <= 60.0][:4]
    assert near
    rows = state[8:].reshape(4, 5)
    assert list(rows[:, 0]) == [1.0] * len(near) + [0.0] * (4 - len(near))
    for row, v in zip(rows, near):  # nearest first: relative position and velocity
        assert row[1:] == pytest.approx([*(v.position - ego.position), *(v.velocity - ego.velocity)], abs=1e-3)
    assert not rows[len(near):].any()


def _world_distance_to_road(network, point):
    """How far (m) a world point lies outside the nearest lane's ground (negative: inside a lane)."""
    gaps = []
    for tos in network.graph.values():
        for lanes in tos.values():
            for lane in lanes:
                s, lat = lane.local_coordinates(point)
                along = max(-s, s - lane.length, 0.0)
                gaps.append(max(abs(lat) - lane.width_at(s) / 2, along))
    return min(gaps)


@pytest.mark.parametrize("task", ["left_turn", "curvy_road"])
def test_distractor_fills_exactly_the_off_road_area(task):
    keyed = make("driving", task, seed=5, distractors="noise")
    clean = make("driving", task, seed=5, distractors="none")
    k_infos, c_infos = _expert_steps(keyed, 12, seed=5)[2], _expert_steps(clean, 12, seed=5)[2]
    # the same scene either way: neither the render nor the distractor touches the simulation
    assert np.array_equal(k_infos[-1]["state"], c_infos[-1]["state"])
    frame_k, frame_c = k_infos[-1]["frame"].transpose(1, 2, 0), c_infos[-1]["frame"].transpose(1, 2, 0)
    off_road = (frame_c == OFFROAD_COLOUR).all(-1)
    assert 0.2 < off_road.mean() < 0.95
    # Outside the off-road area nothing changes; inside it the frame is the distractor video's.
    assert np.array_equal(frame_k[~off_road], frame_c[~off_road])
    video = keyed.pixels.distractor.frame(keyed.pixels.t)
    assert np.array_equal(frame_k[off_road], video[off_road])
    assert not key_mask(frame_k).any()
    # Off-road pixels really are off the road, road-grey pixels on it (0.75 m: a pixel and a half).
    ego = clean.sim.vehicle
    scale = clean.image_size / 64.0
    rng = np.random.default_rng(0)
    grey = (frame_c == ROAD_GREY).all(-1)
    for mask, outside in ((off_road, True), (grey, False)):
        rows, cols = np.nonzero(mask)
        for i in rng.choice(len(rows), 60, replace=False):
            point = ego.position + (np.array([cols[i], rows[i]]) + 0.5 - clean.image_size / 2) / scale
            gap = _world_distance_to_road(clean.sim.road.network, point)
            assert (gap > -0.75) if outside else (gap < 0.75), (task, rows[i], cols[i], gap)


def test_other_vehicles_change_colour_and_traffic_density_varies_between_episodes():
    env = make("driving", "straight", seed=0, observation="state")
    colours, densities = [], set()
    for episode in range(6):
        env.reset(seed=episode)
        sim = env.sim
        (ego, ego_colour), *others = env.vehicle_colours()
        assert ego is sim.vehicle and ego_colour == EGO_COLOUR
        colours.append({c for _, c in others})
        densities.add(env.density)
        count, probability = INTERSECTION_TRAFFIC[env.density]
        assert (sim.config["initial_vehicle_count"], sim.config["spawn_probability"]) == (count, probability)
    assert all(colours) and all(a != b for a, b in zip(colours, colours[1:]))
    assert len(densities) >= 2


def test_reward_is_the_carla_reward_of_the_ego_state():
    env = make("driving", "curvy_road", seed=1, observation="state")
    observations, rewards, infos, _ = _expert_steps(env, 15, seed=1)
    for reward, info in zip(rewards, infos[1:]):
        state = info["state"]
        assert reward == pytest.approx(carla_reward(state[4], state[5], state[6]), abs=1e-4)
    assert np.mean(rewards) > 2.0  # the expert keeps near the lane centre and aligned with it


def test_a_crash_ends_the_episode_and_costs_its_collision_impulse():
    env = make("driving", "curvy_road", seed=2, observation="state")
    env.reset(seed=2)
    sim = env.sim
    ego, other = sim.vehicle, next(v for v in sim.road.vehicles if v is not sim.vehicle)
    other.position = ego.position + 6.0 * ego.direction  # stopped 1 m ahead of the ego's bumper
    other.heading, other.speed, other.target_speed = ego.heading, 0.0, 0.0
    speed = ego.speed
    _, reward, terminated, truncated, info = env.step(np.array([1.0, 0.0]))
    assert terminated and not truncated and ego.crashed and info["success"] == 0.0
    # the impact is at about the ego's speed (10 m/s, plus what full throttle adds before impact)
    assert collision_intensity(speed) <= sim.collision_intensity <= collision_intensity(speed + 1.0)
    state = info["state"]
    assert reward == pytest.approx(carla_reward(state[4], state[5], state[6], sim.collision_intensity), abs=1e-4)
    assert reward < carla_reward(state[4], state[5], state[6]) - 1.0


def test_expert_turns_right_to_the_exit_without_collision():
    env = make("driving", "right_turn", seed=0, observation="state")
    _, _, infos, done = _expert_steps(env, 100, seed=0)
    assert done and infos[-1]["success"] == 1.0
    assert all(info["success"] == 0.0 for info in infos[:-1])
    assert env.sim.vehicle.lane_index[:2] == ("il3", "o3") and not env.sim.vehicle.crashed


def test_expert_follows_the_curvy_road():
    env = make("driving", "curvy_road", seed=3, observation="state")
    _, _, infos, done = _expert_steps(env, 60, seed=3)
    assert not done
    progress = [info["state"][7] for info in infos]
    assert progress[-1] * CURVY_GOAL_DISTANCE > 80.0  # 60 steps of 0.2 s at up to 10 m/s: past the first bend
    assert np.all(np.diff(progress) >= -1e-6) and not env.sim.vehicle.crashed
    assert isinstance(env.sim, CurvyRoadScenario)


def test_a_seed_fixes_the_whole_episode():
    def run(seed):
        env = make("driving", "left_turn", seed=seed, distractors="noise")
        observations, rewards, infos, _ = _expert_steps(env, 8, seed=seed)
        return np.stack(observations), np.array(rewards), np.stack([i["state"] for i in infos])

    a, b, c = run(7), run(7), run(8)
    for x, y in zip(a, b):
        assert np.array_equal(x, y)
    assert not np.array_equal(a[2], c[2])


def test_unseeded_resets_continue_the_envs_own_sequence():
    first, second = (DrivingEnv("straight", seed=4, observation="state") for _ in range(2))
    states = [[env.reset()[1]["state"] for _ in range(3)] for env in (first, second)]
    assert all(np.array_equal(x, y) for x, y in zip(*states))
    assert not np.array_equal(states[0][0], states[0][1])


@pytest.mark.parametrize("task", ["straight", "curvy_road"])
def test_lane_locator_picks_highway_envs_closest_lane(task):
    from highway_env.road.road import RoadNetwork

    from tarp_core.envs.driving import LaneLocator

    env = make("driving", task, seed=0, observation="state")
    network = env.sim.road.network
    assert isinstance(network.get_closest_lane_index, LaneLocator)  # installed on the env's network
    locator = LaneLocator(network)
    lanes = {index: network.get_lane(index) for index in locator.indexes}
    rng = np.random.default_rng(0)
    for _ in range(300):
        position = rng.uniform(-120, 130, 2)
        heading = None if rng.uniform() < 0.2 else rng.uniform(-4, 4)
        expected = RoadNetwork.get_closest_lane_index(network, position, heading)
        assert locator(position, heading) == expected
        chosen = lanes[expected].distance_with_heading(position, heading)
        assert locator.distances(position, heading).min() == pytest.approx(chosen, abs=1e-9)


def test_ego_prediction_matches_highway_envs_off_its_route():
    from highway_env.vehicle.kinematics import Vehicle

    env = make("driving", "curvy_road", seed=0, observation="state")
    env.reset(seed=0)
    ego = env.sim.vehicle
    assert ego.route is None
    ego.act({"acceleration": 2.0, "steering": 0.15})
    times = np.arange(0.25, 3.0, 0.25)
    mine, theirs = ego.predict_trajectory_constant_speed(times), Vehicle.predict_trajectory_constant_speed(ego, times)
    assert np.allclose(mine[0], theirs[0]) and np.allclose(mine[1], theirs[1])
