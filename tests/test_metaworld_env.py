"""The metaworld env: upright keyed pixels, one renderer per env, seeded goals, 500-step episodes, experts."""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from tarp_core.envs import get_suite, make
from tarp_core.envs.distractors import KEY_COLOUR, key_mask
from tarp_core.policies import get_expert

SUITE = get_suite("metaworld")
STEPS = 4
TASK = "button-press"


def _near_key(frame, tol=90):
    """Pixels within `tol` of the key colour in every channel (a fringe of a blended key)."""
    return (np.abs(frame.astype(int) - np.array(KEY_COLOUR)) <= tol).all(-1)


def _rollout(spec, task=TASK, seed=0, split="train", steps=STEPS):
    """Composited frames, the raw keyed renders of the same scenes, and the infos of one episode."""
    env = make("metaworld", task, seed=seed, distractors=spec, split=split)
    rng = np.random.default_rng(seed)
    frames, raws, infos = [], [], []
    try:
        obs, info = env.reset(seed=seed)
        for t in range(steps + 1):
            if t:
                obs, _, _, _, info = env.step(rng.uniform(-1, 1, 4))
            assert obs.shape == (9, 64, 64) and obs.dtype == np.uint8
            frames.append(obs[-3:].transpose(1, 2, 0))
            raws.append(env._renderer.render(env._env.data))  # the same scene before compositing
            infos.append(info)
    finally:
        env.close()
    return np.array(frames), np.array(raws), infos


@pytest.fixture(scope="module")
def rendered():
    return {(spec, split): _rollout(spec, split=split)
            for spec, split in (("images", "train"), ("images", "validation"), ("noise", "train"), ("none", "train"))}


def test_suite_lists_the_paper_tasks():
    assert len(SUITE.pretrain_tasks) == 15 and len(SUITE.target_tasks) == 6
    assert not set(SUITE.pretrain_tasks) & set(SUITE.target_tasks)
    assert {"push-back", "door-lock", "coffee-button"} <= set(SUITE.pretrain_tasks)
    assert SUITE.target_tasks == ("button-press-wall", "plate-slide-back-side", "handle-press-side", "door-unlock",
                                  "coffee-pull", "push-wall")
    assert (SUITE.image_size, SUITE.frame_stack, SUITE.action_repeat, SUITE.channels) == (64, 3, 2, 3)


def test_observation_info_and_upright_view(rendered):
    frames, raws, infos = rendered[("images", "train")]
    assert set(infos[1]) >= {"state", "background_id", "success", "frame"}
    assert infos[0]["state"].shape == (39,) and infos[0]["state"].dtype == np.float32
    assert infos[0]["success"] == 0.0 and infos[0]["background_id"] >= 0
    # Upright: the background (keyed floor and sky) fills the top of the view, the table its bottom.
    background = key_mask(raws[0])
    assert background[:16].mean() > 0.6, "the top rows should show the background behind the robot"
    assert background[44:60, 8:56].mean() < 0.2, "the table should fill the lower middle of the view"


def test_key_is_exact_and_shows_the_distractor(rendered):
    frames, raws, infos = rendered[("images", "train")]
    keyed = key_mask(raws)
    assert 0.2 < keyed.mean() < 0.8
    assert not (_near_key(raws) & ~keyed).any(), "multisampling or haze left key-coloured fringes"
    assert not key_mask(frames).any(), "key-colour pixels left after compositing"
    assert np.array_equal(frames[~keyed], raws[~keyed])  # robot, table and objects untouched


def test_background_changes_with_the_video_and_the_scene_does_not(rendered):
    """Same seed, same actions: the physics is identical whatever video shows; only keyed pixels change."""
    base_frames, base_raws, base_infos = rendered[("images", "train")]
    keyed = key_mask(base_raws)
    for key in (("images", "validation"), ("noise", "train")):
        frames, raws, infos = rendered[key]
        assert np.array_equal(np.array([i["state"] for i in infos]), np.array([i["state"] for i in base_infos]))
        assert np.array_equal(key_mask(raws), keyed)
        assert np.array_equal(frames[~keyed], base_frames[~keyed]), f"{key}: robot pixels changed"
        assert np.abs(frames[keyed].astype(int) - base_frames[keyed]).mean() > 10, f"{key}: background unchanged"
    # The video moves from step to step.
    both = keyed[0] & keyed[1]
    assert np.any(base_frames[0][both] != base_frames[1][both])


def test_none_keeps_the_scene_own_floor_and_sky(rendered):
    frames, raws, infos = rendered[("none", "train")]
    assert not key_mask(raws).any() and not _near_key(frames, tol=60).any()
    assert {i["background_id"] for i in infos} == {-1}


def test_seeded_resets_pick_mt1_goals():
    env = make("metaworld", "push", seed=0, observation="state")
    try:
        starts = {}
        for seed in range(6):
            obs, info = env.reset(seed=seed)
            starts[seed] = (env.goal_index, obs.copy())
            env.step(env.action_space.sample())
        again, _ = env.reset(seed=3)
        assert np.array_equal(again, starts[3][1]) and env.goal_index == starts[3][0]
        goals = {tuple(np.round(obs[36:39], 4)) for _, obs in starts.values()}
        objects = {tuple(np.round(obs[4:7], 4)) for _, obs in starts.values()}
        assert len(goals) > 1 and len(objects) > 1, "goal and object positions are randomised per episode"
        # Each start is one of the task's 50 MT1 training goals.
        from tarp_core.envs.metaworld import mt1_tasks
        import pickle

        rand_vecs = [pickle.loads(t.data)["rand_vec"] for t in mt1_tasks("push")]
        assert len(rand_vecs) == 50
        index, obs = starts[0]
        # push's random vector is (object xyz, goal xyz); the goal keeps the object's height.
        np.testing.assert_allclose(obs[36:38], rand_vecs[index][3:5], atol=1e-6)
        np.testing.assert_allclose(obs[4:6], rand_vecs[index][0:2], atol=1e-3)
    finally:
        env.close()


def test_episodes_truncate_after_500_env_steps():
    env = make("metaworld", "door-lock", seed=0, observation="state")
    try:
        env.reset(seed=1)
        flags = []
        for _ in range(250):
            _, reward, terminated, truncated, info = env.step(env.action_space.sample())
            flags.append((terminated, truncated))
        assert flags[-1] == (False, True) and all(f == (False, False) for f in flags[:-1])
        assert env._env.curr_path_length == 500
        env.reset()  # a fresh episode after truncation
        assert env._env.curr_path_length == 0
    finally:
        env.close()
    odd = make("metaworld", "door-lock", seed=0, observation="state", action_repeat=3)
    try:
        odd.reset(seed=1)
        steps = 1
        while not odd.step(odd.action_space.sample())[3]:
            steps += 1
        assert steps == 167 and odd._env.curr_path_length == 500  # 166 x 3 + 2
    finally:
        odd.close()


ALONE = textwrap.dedent("""
    import json, sys
    import numpy as np
    from tarp_core.envs import make
    env = make("metaworld", "door-open", seed=5, distractors="images")
    env.reset(seed=5)
    rng = np.random.default_rng(0)
    frames = [env.step(rng.uniform(-1, 1, 4))[0][-3:].tolist() for _ in range(3)]
    kept = make("metaworld", "push", seed=1, distractors="noise")  # left open until exit
    kept.reset(); kept.step(kept.action_space.sample())
    print(json.dumps(frames))
""")


def test_two_envs_in_one_process_render_like_one_env_alone():
    result = subprocess.run([sys.executable, "-c", ALONE], capture_output=True, text=True, timeout=600,
                            env=dict(os.environ, MUJOCO_GL="egl"))
    assert result.returncode == 0, result.stderr
    assert "Traceback" not in result.stderr and "Exception ignored" not in result.stderr, result.stderr
    alone = np.array(json.loads(result.stdout), np.uint8)

    a = make("metaworld", "door-open", seed=5, distractors="images")
    b = make("metaworld", "coffee-push", seed=7, distractors="images")
    try:
        a.reset(seed=5)
        b.reset(seed=7)
        rng, other = np.random.default_rng(0), np.random.default_rng(1)
        together = []
        for _ in range(3):  # interleaved: b renders between every two renders of a
            together.append(a.step(rng.uniform(-1, 1, 4))[0][-3:])
            b.step(other.uniform(-1, 1, 4))
    finally:
        a.close()
        b.close()
    assert np.array_equal(np.array(together), alone)


@pytest.mark.parametrize("task", ["door-lock", "button-press-wall"])
def test_scripted_expert_succeeds_with_action_repeat_2(task):
    env = make("metaworld", task, seed=0, observation="state")
    expert = get_expert("metaworld", task)
    try:
        obs, info = env.reset(seed=11)
        successes, done = [info["success"]], False
        while not done:
            state = info["state"].copy()
            action = expert.act(obs, info)
            assert np.array_equal(info["state"], state), "the expert must not edit info['state']"
            assert action.dtype == np.float32 and np.all(np.abs(action) <= 1)
            obs, _, terminated, truncated, info = env.step(action)
            successes.append(info["success"])
            done = terminated or truncated
    finally:
        env.close()
    assert successes[0] == 0.0 and max(successes) == 1.0
    assert len(successes) == 251


def test_door_open_expert_leaves_the_state_alone():
    """Meta-World's door-open policy edits its parsed observation in place; ours acts on a copy."""
    env = make("metaworld", "door-open", seed=0, observation="state")
    try:
        obs, info = env.reset(seed=0)
        before = info["state"].copy()
        get_expert("metaworld", "door-open").act(obs, info)
        assert np.array_equal(info["state"], before) and np.array_equal(obs, before)
    finally:
        env.close()


def _episode_success(task, policy, seed):
    env = make("metaworld", task, seed=0, observation="state")
    try:
        obs, info = env.reset(seed=seed)
        success, done = 0.0, False
        while not done:
            obs, _, terminated, truncated, info = env.step(policy.act(obs, info))
            success = max(success, info["success"])
            done = terminated or truncated
    finally:
        env.close()
    return success


def test_handle_pull_side_expert_is_adapted_to_action_repeat_2():
    """On this start Meta-World's own policy lets go of the handle at repeat 2; ours pulls it up."""
    from tarp_core.data.datasets import episode_seed
    from tarp_core.policies.metaworld_experts import ScriptedPolicy

    seed = episode_seed(0, 4)
    assert _episode_success("handle-pull-side", ScriptedPolicy("handle-pull-side", action_repeat=1), seed) == 0.0
    assert _episode_success("handle-pull-side", get_expert("metaworld", "handle-pull-side"), seed) == 1.0
