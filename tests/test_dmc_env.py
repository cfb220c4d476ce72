"""The dmc walker env's pixel side: colour-keyed distractors in the sky, state untouched, clean exit."""

import subprocess
import sys
import textwrap

import numpy as np
import pytest
from PIL import Image

from tarp_core.envs import make
from tarp_core.envs.distractors import KEY_COLOUR, key_mask
from tarp_core.errors import BadInput

STEPS = 6


def _near_key(frame, tol=90):
    """Pixels within `tol` of the key colour in every channel (a fringe of a blended key)."""
    return (np.abs(frame.astype(int) - np.array(KEY_COLOUR)) <= tol).all(-1)


def _episode(spec, seed=0, episodes=1, **options):
    """Frames (episodes, STEPS+1, H, W, 3), the raw keyed render of each frame, and the infos."""
    env = make("dmc", "walk", seed=seed, distractors=spec, **options)
    rng = np.random.default_rng(seed)
    frames, raws, infos = [], [], []
    try:
        for _ in range(episodes):
            obs, info = env.reset()
            ep_frames, ep_raws, ep_infos = [], [], [info]
            for t in range(STEPS + 1):
                if t:
                    obs, _, _, _, info = env.step(rng.uniform(-1, 1, env.action_space.shape))
                    ep_infos.append(info)
                assert obs.shape == (9, env.image_size, env.image_size) and obs.dtype == np.uint8
                ep_frames.append(obs[-3:].transpose(1, 2, 0))
                ep_raws.append(env._renderer.render())  # the same scene before compositing
            frames.append(ep_frames), raws.append(ep_raws), infos.append(ep_infos)
    finally:
        env.close()
    return np.array(frames), np.array(raws), infos


@pytest.fixture(scope="module")
def rendered():
    return {spec: _episode(spec, episodes=2) for spec in ("images", "noise", "none")}


@pytest.mark.parametrize("spec", ["images", "noise"])
def test_key_is_exact_and_fully_replaced(rendered, spec):
    frames, raws, _ = rendered[spec]
    keyed = key_mask(raws)
    # The sky is keyed (a sizeable part of the view) and there is no blended fringe around it.
    assert keyed.mean() > 0.2
    assert not (_near_key(raws) & ~keyed).any(), "multisampling or haze left key-coloured fringes"
    assert not key_mask(frames).any(), "key-colour pixels left after compositing"
    # Outside the key nothing is touched: the floor and the walker stay opaque.
    assert np.array_equal(frames[~keyed], raws[~keyed])


def test_none_shows_the_scene_own_sky(rendered):
    frames, raws, infos = rendered["none"]
    assert not key_mask(raws).any() and not _near_key(frames, tol=60).any()
    assert {info["background_id"] for ep in infos for info in ep} == {-1}


@pytest.mark.parametrize("spec", ["images", "noise"])
def test_background_moves_each_step_and_changes_each_episode(rendered, spec):
    frames, raws, infos = rendered[spec]
    sky = key_mask(raws)
    for ep in range(2):
        for t in range(STEPS):
            both = sky[ep, t] & sky[ep, t + 1]
            assert np.any(frames[ep, t][both] != frames[ep, t + 1][both]), f"sky frozen at step {t}"
        ids = {info["background_id"] for info in infos[ep]}
        assert len(ids) == 1 and ids.pop() >= 0
    assert infos[0][0]["background_id"] != infos[1][0]["background_id"]
    both = sky[0, 0] & sky[1, 0]
    assert np.abs(frames[0, 0][both].astype(int) - frames[1, 0][both]).mean() > 5


def test_sky_differs_across_distractor_kinds(rendered):
    sky = key_mask(rendered["images"][1][0, 0])  # same seed, same physics: same sky region
    skies = {spec: rendered[spec][0][0, 0][sky].astype(int) for spec in rendered}
    for a, b in (("images", "noise"), ("images", "none"), ("noise", "none")):
        assert np.abs(skies[a] - skies[b]).mean() > 10, (a, b)


def test_distractors_leave_the_state_untouched(rendered):
    # Same seed and actions: the oracle state is identical whatever is drawn behind the walker.
    states = {spec: np.array([i["state"] for ep in infos for i in ep]) for spec, (_, _, infos) in rendered.items()}
    assert np.array_equal(states["images"], states["none"]) and np.array_equal(states["noise"], states["none"])
    env = make("dmc", "walk", seed=0, observation="state")
    obs, info = env.reset()
    assert np.array_equal(obs, states["none"][0]) and obs.shape == (24,)
    assert "background_id" in info and "frame" not in info


def test_validation_split_and_davis_folder_render(tmp_path):
    for i, colour in enumerate([(250, 120, 0), (0, 120, 250), (120, 250, 0)]):
        folder = tmp_path / "JPEGImages" / "480p" / f"clip{i}"
        folder.mkdir(parents=True)
        for t in range(3):
            image = np.full((48, 80, 3), colour, np.uint8)
            image[:, 10 * t: 10 * t + 8] = 255
            Image.fromarray(image).save(folder / f"{t:05d}.jpg")
    frames, raws, infos = _episode(f"davis:{tmp_path}", split="validation")
    assert infos[0][0]["background_id"] == 0  # one validation video of three
    sky = key_mask(raws[0, 0])
    assert np.abs(frames[0, 0][sky].mean(0) - (120, 250, 0)).max() < 40
    assert not key_mask(frames).any()
    val_images = _episode("images", split="validation")
    assert not key_mask(val_images[0]).any()


def test_davis_path_with_no_frames_is_bad_input(tmp_path):
    with pytest.raises(BadInput, match="no distractor frames found in"):
        make("dmc", "walk", distractors=f"davis:{tmp_path / 'nowhere'}")
    with pytest.raises(BadInput, match="accepted: images, davis:<dir>, noise, none"):
        make("dmc", "walk", distractors="videos")


def test_walk_back_rewards_moving_backwards():
    from tarp_core.envs.dmc import load_dm_env

    rewards = {}
    for task in ("walk", "walk_back"):
        env = load_dm_env(task, seed=0)
        env.reset()
        physics = env.physics
        physics.data.qpos[:] = 0
        physics.data.qpos[0] = 0.0  # rootz: standing height (torso body starts at 1.3)
        physics.data.qvel[:] = 0
        physics.data.qvel[1] = -1.5  # rootx: moving in -x at walking speed
        physics.forward()
        rewards[task] = env.task.get_reward(physics)
    assert rewards["walk_back"] > 0.8 > rewards["walk"]


def test_no_tracebacks_at_exit():
    script = textwrap.dedent("""
        from tarp_core.envs import make
        closed = make("dmc", "walk", seed=0, distractors="images")
        closed.reset(); closed.step(closed.action_space.sample()); closed.close()
        kept = make("dmc", "walk", seed=1, distractors="noise")  # left open until exit
        kept.reset(); kept.step(kept.action_space.sample())
        print("ok")
    """)
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "ok"
    assert "Traceback" not in result.stderr and "Exception ignored" not in result.stderr, result.stderr


def test_seeded_reset_repeats_the_episode_start():
    env = make("dmc", "walk", seed=0, distractors="images")
    try:
        first, info = env.reset(seed=3)
        env.step(env.action_space.sample())
        assert env.reset()[1]["background_id"] != info["background_id"]
        again, info_again = env.reset(seed=3)
        assert info_again["background_id"] == info["background_id"]
        assert np.array_equal(again, first)
        assert env.distractors == "images"
    finally:
        env.close()
