"""Distracting Control's difficulty: the spec's `@<difficulty>`, camera motion and colour shifts on dmc and
metaworld, determinism, and difficulty 0 leaving today's frames untouched."""

import hashlib
import os
import subprocess
import sys
from types import SimpleNamespace

import h5py
import numpy as np
import pytest

from tarp_core.envs import make
from tarp_core.envs.distractors import (DIFFICULTY_SCALE, DistractorSpec, composite, key_mask, make_distractor,
                                        parse_difficulty)
from tarp_core.envs.pixels import PixelObservation
from tarp_core.envs.scene_distractions import camera_ranges
from tarp_core.errors import BadInput
from tarp_core.report.curves import group_runs

# sha256 of the observations of `_digest` below, recorded before the difficulty existed (this machine
# image's Mesa llvmpipe): a spec without a difficulty, or at difficulty 0, must still give these bytes.
TODAY = {
    ("dmc", "walk", "images"): "f35ee56bda78d106233234d399aa60a13cde2009ee6307da17e8fb20a3f9e4bc",
    ("dmc", "walk", "none"): "960fcd58d7555a652c3255a7842af7c4305740958b14730f62664e38c1d9670e",
    ("metaworld", "push", "images"): "6dda7cff81086e31e1250040097e649158782318e6f2b61b18bd71820e6db5ef",
    ("metaworld", "push", "none"): "23a32ecd7f279cf311ccd1c72a32189e9543702bd27fbe8f74134997435f4256",
}


def _rollout(suite, task, distractors, seed=3, steps=6, env=None):
    """Observations of a seeded reset, `steps` fixed random actions and one unseeded reset."""
    env = env or make(suite, task, seed=seed, distractors=distractors)
    rng = np.random.default_rng(0)
    frames = [env.reset(seed=seed)[0]]
    for _ in range(steps):
        frames.append(env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))[0])
    frames.append(env.reset()[0])
    return env, frames


def _digest(suite, task, distractors):
    env, frames = _rollout(suite, task, distractors)
    env.close()
    h = hashlib.sha256()
    for f in frames:
        h.update(f.tobytes())
    return h.hexdigest()


# -- the spec -------------------------------------------------------------------------------------

@pytest.mark.parametrize("text, kind, path, difficulty, canonical", [
    ("images", "images", None, 0.0, "images"),
    ("images@hard", "images", None, 0.3, "images@hard"),
    ("images@0.3", "images", None, 0.3, "images@hard"),
    (" noise @ easy ", "noise", None, 0.1, "noise@easy"),
    ("none@medium", "none", None, 0.2, "none@medium"),
    ("images@0.25", "images", None, 0.25, "images@0.25"),
    ("images@0", "images", None, 0.0, "images"),
    ("images@1", "images", None, 1.0, "images@1"),
    ("davis:/data/DAVIS@hard", "davis", "/data/DAVIS", 0.3, "davis:/data/DAVIS@hard"),
    ("davis:/d@ta@0", "davis", "/d@ta", 0.0, "davis:/d@ta@0"),
])
def test_spec_parses_difficulty_and_round_trips(text, kind, path, difficulty, canonical):
    spec = DistractorSpec.parse(text)
    assert (spec.kind, spec.path, spec.difficulty) == (kind, path, difficulty)
    assert str(spec) == canonical and DistractorSpec.parse(canonical) == spec


def test_difficulty_scale_is_distracting_controls():
    assert DIFFICULTY_SCALE == {"easy": 0.1, "medium": 0.2, "hard": 0.3}
    hard = camera_ranges(0.3)
    assert hard["vertical_delta"] == pytest.approx(np.pi / 2 * 0.3) and hard["max_vel"] == pytest.approx(0.12)
    # the videos a split shows: 4 at easy, 8 at medium, all at hard (DIFFICULTY_NUM_VIDEOS)
    counts = {level: make_distractor(f"noise@{level}", 8).num_videos for level in ("easy", "medium", "hard")}
    assert counts == {"easy": 4, "medium": 8, "hard": make_distractor("noise", 8).num_videos}


@pytest.mark.parametrize("text", ["images@extreme", "images@1.5", "images@-0.1", "images@nan", "images@",
                                  "images@inf", "davis:/d@ta"])
def test_bad_difficulty_is_one_line_naming_the_accepted_values(text):
    with pytest.raises(BadInput) as err:
        DistractorSpec.parse(text)
    message = str(err.value)
    assert "\n" not in message and "easy, medium, hard or a number in [0, 1]" in message and repr(text) in message


def test_with_difficulty_and_conflicts():
    assert str(DistractorSpec.parse("images").with_difficulty("hard")) == "images@hard"
    assert str(DistractorSpec.parse("images@hard").with_difficulty("0.3")) == "images@hard"
    with pytest.raises(BadInput, match="give it once"):
        DistractorSpec.parse("images@easy").with_difficulty("hard")
    with pytest.raises(BadInput, match="'2'"):
        parse_difficulty("2")


def test_a_suite_without_scene_distractions_refuses_a_difficulty():
    def render():
        return np.zeros((8, 8, 3), np.uint8)

    assert PixelObservation(render, 8, 1, distractors="noise@0").scene is None
    with pytest.raises(BadInput, match="dmc and metaworld"):
        PixelObservation(render, 8, 1, distractors="noise@hard")


def _tarp(args, cwd):
    env = dict(os.environ, MUJOCO_GL="egl")
    return subprocess.run([sys.executable, "-m", "tarp_cli", "--db", f"sqlite:///{cwd}/runs.db", *args],
                          cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("args, fragment", [
    (["--distractors", "images@extreme"], "'extreme'"),
    (["--difficulty", "2"], "'2'"),
    (["--distractors", "images@easy", "--difficulty", "hard"], "give it once"),
])
def test_cli_refuses_bad_difficulty_in_one_line(tmp_path, args, fragment):
    result = _tarp(["collect", "--tasks", "walk", "--episodes", "1", "--max-steps", "2", *args], tmp_path)
    assert result.returncode == 2, result.stderr
    lines = [line for line in result.stderr.strip().splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in result.stderr and fragment in lines[0], result.stderr


def test_collect_records_the_difficulty_in_the_dataset(tmp_path):
    out = tmp_path / "walk.h5"
    result = _tarp(["collect", "--tasks", "walk", "--episodes", "1", "--max-steps", "3", "--policy", "random",
                    "--difficulty", "hard", "--out", str(out)], tmp_path)
    assert result.returncode == 0, result.stderr
    with h5py.File(out, "r") as f:
        assert f.attrs["distractors"] == "images@hard"


# -- difficulty 0 is today's frames -------------------------------------------------------------------

@pytest.mark.parametrize("suite, task", [("dmc", "walk"), ("metaworld", "push")])
@pytest.mark.parametrize("base", ["images", "none"])
def test_no_or_zero_difficulty_gives_todays_frames_byte_for_byte(suite, task, base):
    for spec in (base, f"{base}@0"):
        assert _digest(suite, task, spec) == TODAY[(suite, task, base)], spec


# -- camera and colour at easy and hard ------------------------------------------------------------

def _walker_colours_and_camera(spec, episodes=6, steps=12):
    """Per episode: the 'grid' (floor) and 'self' (walker) material RGB, and the camera's offsets from the
    centre of mass it orbits, one per step."""
    env = make("dmc", "walk", seed=1, distractors=spec)
    model, data = env._env.physics.model, env._env.physics.data
    out = []
    for episode in range(episodes):
        env.reset(seed=100 + episode)
        colours = {name: model.mat_rgba[model.name2id(name, "material"), :3].copy() for name in ("grid", "self")}
        offsets = []
        for _ in range(steps):
            env.step(np.zeros(env.action_space.shape, np.float32))
            env.render_frame()
            offsets.append(np.array(data.cam_xpos[0]) - np.array(data.subtree_com[1]))
        out.append((colours, np.array(offsets)))
    env.close()
    return out


def _angles(offset):
    return np.arctan2(offset[:, 1], offset[:, 0]), np.arctan2(np.hypot(offset[:, 0], offset[:, 1]), offset[:, 2])


def test_walker_colours_shift_within_the_difficultys_range():
    original = {"grid": np.array([1.0, 1.0, 1.0]), "self": np.array([0.7, 0.5, 0.3])}
    largest = {}
    for level, scale in (("easy", 0.1), ("hard", 0.3)):
        episodes = _walker_colours_and_camera(f"none@{level}", episodes=6, steps=1)
        shifts = np.array([[c[name] - original[name] for name in original] for c, _ in episodes])
        assert np.all(np.abs(shifts) <= scale + 1e-6) and np.all(shifts[:, 0] <= 1e-6)  # the white floor only darkens
        assert len({c["self"].tobytes() for c, _ in episodes}) == len(episodes)  # a fresh colour each episode
        largest[level] = np.abs(shifts).max()
    assert largest["hard"] > 0.1 > largest["easy"] > 0.0


def test_walker_camera_moves_smoothly_within_the_difficultys_range():
    base_azimuth, base_polar = -np.pi / 2, np.arctan2(2.0, 0.7)  # camera "side": (0, -2, 0.7) from the walker
    largest = {}
    for level, scale in (("easy", 0.1), ("hard", 0.3)):
        ranges = camera_ranges(scale)
        episodes = _walker_colours_and_camera(f"none@{level}")
        step_limit = 1.5 * 2 * ranges["max_vel"] * np.hypot(2.0, 0.7) / 4 + 1e-6  # two control steps per agent step
        deviation = 0.0
        for _, offsets in episodes:
            azimuth, polar = _angles(offsets)
            assert np.all(np.abs(azimuth - base_azimuth) <= ranges["horizontal_delta"] + 1e-6)
            assert np.all(np.abs(polar - base_polar) <= ranges["vertical_delta"] + 1e-6)
            assert np.all(polar <= np.pi / 2 + 1e-6)  # Distracting Control keeps the walker's camera above
            moves = np.linalg.norm(np.diff(offsets, axis=0), axis=1)
            assert np.all(moves <= step_limit) and np.any(moves > 1e-4)  # it moves, and smoothly
            deviation = max(deviation, np.abs(azimuth - base_azimuth).max())
        largest[level] = deviation
    assert largest["hard"] > camera_ranges(0.1)["horizontal_delta"] + 1e-6 > largest["easy"]


def test_hard_frames_differ_from_easy_and_keep_the_colour_key_exact():
    env, none = _rollout("dmc", "walk", "images", steps=3)
    env.close()
    for spec in ("images@easy", "images@hard"):
        env, frames = _rollout("dmc", "walk", spec, steps=3)
        env.close()
        assert all(not key_mask(f[-3:].transpose(1, 2, 0)).any() for f in frames)  # every key pixel composited
        assert not np.array_equal(frames[1], none[1])
    env, frames = _rollout("metaworld", "push", "images@hard", steps=3)
    env.close()
    assert all(not key_mask(f[-3:].transpose(1, 2, 0)).any() for f in frames)


def test_metaworld_camera_moves_and_colours_shift_but_the_floor_key_stays():
    env = make("metaworld", "push", seed=0, distractors="images@hard")
    model, data = env._env.model, env._env.data
    env.reset(seed=4)
    floor = model.geom_matid[model.geom("floor").id]
    env.render_frame()
    assert np.allclose(model.mat_rgba[floor, :3], [1.0, 0.0, 1.0])  # keyed, never recoloured
    first = np.array(data.cam_xpos[env.pixels.scene.camera])
    env.step(np.zeros(4, np.float32))
    env.render_frame()
    moved = np.linalg.norm(np.array(data.cam_xpos[env.pixels.scene.camera]) - first)
    env.reset(seed=5)
    env.render_frame()
    assert np.allclose(model.mat_rgba[floor, :3], [1.0, 0.0, 1.0])
    env.close()
    assert 0 < moved < 0.2


# -- determinism -----------------------------------------------------------------------------------

@pytest.mark.parametrize("suite, task", [("dmc", "walk"), ("metaworld", "push")])
def test_same_seed_gives_identical_frames_whatever_came_before(suite, task):
    env, first = _rollout(suite, task, "images@hard")
    env.close()
    env = make(suite, task, seed=9, distractors="images@hard")
    env.reset()
    for _ in range(4):  # another episode's draws first: the seeded reset must not depend on them
        env.step(env.action_space.sample())
    env.reset(seed=11)
    _, again = _rollout(suite, task, "images@hard", env=env)
    env.close()
    assert len(first) == len(again) and all(np.array_equal(a, b) for a, b in zip(first, again))
    env, other = _rollout(suite, task, "images@hard", seed=4)
    env.close()
    assert not np.array_equal(first[0], other[0])


# -- the report ------------------------------------------------------------------------------------

def _record(i, method, distractors):
    config = {"distractors": distractors} if distractors else {}
    return SimpleNamespace(id=i, suite="dmc", task="run", method=method, seed=i, status="completed", config=config)


def test_report_groups_by_difficulty_only_when_runs_differ():
    series = {i: ([0, 10], [1.0, 2.0]) for i in range(1, 6)}
    same = [_record(1, "atc", "images"), _record(2, "atc", None), _record(3, "tarp-bc", "images")]
    assert sorted(g.label for g in group_runs(same, series)) == ["atc", "tarp-bc"]
    mixed = same + [_record(4, "atc", "images@hard"), _record(5, "atc", "images@0.3")]
    groups = {g.label: len(g.curves) for g in group_runs(mixed, series)}
    assert groups == {"atc [difficulty 0]": 2, "atc [hard]": 2, "tarp-bc [difficulty 0]": 1}
    varied = group_runs(mixed, series, variants={4: "random"})
    assert "atc [random, hard]" in {g.label for g in varied}


def test_composite_is_unchanged_by_difficulty():
    # the background axis is what it was: the same video frames at difficulty 0 and hard (hard limits nothing)
    a, b = make_distractor("images", 8), make_distractor("images@hard", 8)
    a.reset(np.random.default_rng(0)), b.reset(np.random.default_rng(0))
    frame = np.full((8, 8, 3), (255, 0, 255), np.uint8)
    assert np.array_equal(composite(frame.copy(), a.frame(5)), composite(frame.copy(), b.frame(5)))
