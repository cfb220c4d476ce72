"""The one pixel pipeline (tarp_core.envs.pixels): resize, stack, distractor lifecycle, and every suite using it."""

import importlib.util

import numpy as np
import pytest

from tarp_core.envs import make
from tarp_core.envs.distractors import KEY_COLOUR, key_mask
from tarp_core.envs.pixels import AreaResize, PixelObservation


class Scene:
    """A scene whose frame shows its step count in the top rows and the key colour below."""

    def __init__(self, shape=(24, 24, 3)):
        self.shape, self.count = shape, 0

    def render(self):
        frame = np.empty(self.shape, np.uint8)
        frame[:] = KEY_COLOUR
        frame[: self.shape[0] // 3] = self.count % 256
        return frame


def test_stack_is_channels_first_oldest_first_and_the_reset_fills_it():
    scene = Scene()
    pixels = PixelObservation(scene.render, image_size=24, frame_stack=3, distractors="none")
    assert pixels.observation_space.shape == (9, 24, 24) and pixels.observation_space.dtype == np.uint8
    assert pixels.reset(np.random.default_rng(0), seeded=True) == -1 and pixels.distractors == "none"
    obs, frame = pixels.observe(first=True)
    assert frame.shape == (3, 24, 24) and np.array_equal(obs, np.concatenate([frame] * 3))
    history = [frame]
    for step in range(1, 5):
        scene.count = step
        obs, frame = pixels.observe(first=False)
        history.append(frame)
        stack = [history[max(i, 0)] for i in range(len(history) - 3, len(history))]
        assert np.array_equal(obs, np.concatenate(stack))
        assert obs[-3, 0, 0] == step and obs[0, 0, 0] == max(step - 2, 0)  # oldest first
    obs[:] = 0  # a copy: the caller may keep or change it
    assert pixels.observe(first=False)[0].any()


def test_distractor_lifecycle_video_per_episode_frame_per_step():
    scene = Scene()
    pixels = PixelObservation(scene.render, image_size=24, frame_stack=2, distractors="noise")
    assert pixels.keyed and pixels.distractors == "noise"
    rng = np.random.default_rng(5)
    first = pixels.reset(rng, seeded=True)
    frames = [pixels.observe(first=True)[1]]
    frames += [pixels.observe(first=False)[1] for _ in range(3)]
    for t, frame in enumerate(frames):  # the key is replaced by the video's t-th frame, the rest kept
        video = pixels.distractor.frame(t)
        assert np.array_equal(frame.transpose(1, 2, 0)[8:], video[8:]) and (frame[:, :8] == 0).all()
    assert not np.array_equal(frames[0], frames[1])
    second = pixels.reset(rng, seeded=False)  # the next episode shows another video ...
    assert second != first and pixels.t == 0
    again = pixels.reset(np.random.default_rng(5), seeded=True)  # ... and a seeded reset the same one
    assert again == first


def test_resize_is_an_area_average_and_colour_rides_along():
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (40, 60, 3), dtype=np.uint8)
    resize = AreaResize(40, 60, 20)
    out = resize(rgb)
    assert out.shape == (20, 20, 3) and out.dtype == np.uint8
    for c in range(3):  # each channel as a grey frame
        assert np.array_equal(out[..., c], resize(np.ascontiguousarray(rgb[..., c])))
    # 40 rows -> 20: pairs of rows; 60 columns -> 20: triples of columns
    expected = rgb.astype(float).reshape(20, 2, 20, 3, 3).mean((1, 3))
    assert np.abs(out - expected).max() <= 0.5 + 1e-3
    scene = Scene(shape=(48, 72, 3))
    pixels = PixelObservation(scene.render, image_size=24, frame_stack=1, distractors="none")
    pixels.reset(rng, seeded=True)
    assert pixels.observe(first=True)[0].shape == (3, 24, 24)


SUITES = [("dmc", "walk", "images"), ("metaworld", "push", "images"), ("driving", "straight", "images"),
          ("doom", "frags", "none"), ("gym:CartPole-v1", "CartPole-v1", "none")]


@pytest.mark.parametrize("suite,task,spec", SUITES, ids=[s for s, _, _ in SUITES])
def test_suite_observation_is_the_wrapper_stack_of_its_frames(suite, task, spec):
    if suite == "doom" and importlib.util.find_spec("vizdoom") is None:
        pytest.skip("vizdoom is not installed (pip install 'tarp[doom]')")
    env = make(suite, task, seed=1, distractors=spec)
    try:
        assert isinstance(env.pixels, PixelObservation) and env.observation_space == env.pixels.observation_space
        k, c = env.pixels.frame_stack, env.pixels.channels
        rng = np.random.default_rng(0)
        obs, info = env.reset(seed=1)
        frames = [env.pixels.frame().reshape(env.image_size, env.image_size, c).transpose(2, 0, 1)]
        assert np.array_equal(info["frame"], frames[0]) and np.array_equal(obs, np.concatenate([frames[0]] * k))
        assert info["background_id"] == env.pixels.background_id or suite == "doom"
        for _ in range(4):
            if hasattr(env.action_space, "n"):
                action = int(rng.integers(env.action_space.n))
            else:
                action = rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32)
            obs, _, terminated, truncated, info = env.step(action)
            # the wrapper's frame now is the frame the step observed (same scene, same video frame)
            frames.append(env.pixels.frame().reshape(env.image_size, env.image_size, c).transpose(2, 0, 1))
            assert np.array_equal(info["frame"], frames[-1])
            stack = [frames[max(i, 0)] for i in range(len(frames) - k, len(frames))]
            assert np.array_equal(obs, np.concatenate(stack))
            if spec != "none":
                assert not key_mask(info["frame"].transpose(1, 2, 0)).any()
            if terminated or truncated:
                break
    finally:
        env.close()
