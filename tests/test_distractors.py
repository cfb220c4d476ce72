"""Distractor sources: spec parsing, the three video sources, the DAVIS loader, splits, compositing."""

import importlib.util

import numpy as np
import pytest
from PIL import Image

from tarp_core.envs.distractors import (
    KEY_COLOUR, PHOTO_SPLITS, SPEC_FORMS, VIDEO_CACHE, DistractorSpec, NoDistractor, _ping_pong,
    composite, find_videos, key_mask, make_distractor, split_videos,
)
from tarp_core.errors import BadInput

SIZE = 16


# -- spec -------------------------------------------------------------------------------------

@pytest.mark.parametrize("text, kind, path", [
    ("images", "images", None), ("noise", "noise", None), ("none", "none", None),
    (" images ", "images", None), ("davis:/data/DAVIS", "davis", "/data/DAVIS"),
])
def test_spec_parses_and_round_trips(text, kind, path):
    spec = DistractorSpec.parse(text)
    assert (spec.kind, spec.path) == (kind, path)
    assert DistractorSpec.parse(str(spec)) == spec


@pytest.mark.parametrize("text", ["video", "davis", "davis:", "Images", "", "noise:3"])
def test_unknown_spec_names_the_accepted_forms(text):
    with pytest.raises(BadInput) as err:
        DistractorSpec.parse(text)
    message = str(err.value)
    assert repr(text) in message
    assert all(form in message for form in SPEC_FORMS)


def test_unknown_split_is_bad_input():
    with pytest.raises(BadInput, match="validation"):
        make_distractor("images", SIZE, split="test")


# -- the sources --------------------------------------------------------------------------------

def test_none_has_no_frames():
    source = make_distractor("none", SIZE)
    assert isinstance(source, NoDistractor)
    assert source.reset(np.random.default_rng(0)) == -1
    assert source.frame(0) is None


@pytest.mark.parametrize("spec", ["images", "noise"])
def test_source_frames_move_and_change_per_episode(spec):
    source = make_distractor(spec, SIZE, split="validation")
    rng = np.random.default_rng(0)
    ids = []
    for episode in range(3):
        ids.append(source.reset(rng))
        assert 0 <= ids[-1] < source.num_videos
        frames = np.stack([source.frame(t) for t in range(6)])
        assert frames.shape == (6, SIZE, SIZE, 3) and frames.dtype == np.uint8
        assert all(np.any(frames[t] != frames[t + 1]) for t in range(5)), "the background must move every step"
        assert not key_mask(frames).any(), "a background pixel equal to the key colour would be keyed again"
        if episode:
            assert not np.array_equal(frames[0], previous_first)
        previous_first = frames[0]
    assert all(a != b for a, b in zip(ids, ids[1:])), "each episode must show a different video"


@pytest.mark.parametrize("spec", ["images", "noise"])
def test_source_is_deterministic_given_the_rng(spec):
    a, b = make_distractor(spec, SIZE), make_distractor(spec, SIZE)
    VIDEO_CACHE.clear()  # b rebuilds its video rather than sharing a's
    ra, rb = np.random.default_rng(7), np.random.default_rng(7)
    for _ in range(2):
        assert a.reset(ra) == b.reset(rb)
        assert np.array_equal(a.frame(9), b.frame(9))


def test_image_videos_split_is_disjoint_and_real_photos():
    train, validation = PHOTO_SPLITS["train"], PHOTO_SPLITS["validation"]
    assert not set(train) & set(validation)
    assert len(train) >= 2 * len(validation) - 1 and len(validation) >= 4
    assert make_distractor("images", SIZE, "train").num_videos == len(train)
    source = make_distractor("images", SIZE, "validation")
    source.reset(np.random.default_rng(1))
    assert source.frame(0).std() > 5  # a photograph, not a flat colour


def test_ping_pong_plays_back_and_forth():
    assert [_ping_pong(t, 3) for t in range(7)] == [0, 1, 2, 1, 0, 1, 2]
    assert _ping_pong(5, 1) == 0


def test_frame_before_reset_is_an_error():
    with pytest.raises(RuntimeError, match="reset"):
        make_distractor("images", SIZE).frame(0)


# -- davis: folders of frames ---------------------------------------------------------------------

def _write_video(folder, colour, frames=4, ext="jpg", size=(40, 24)):
    """Frames of one flat colour with a bright bar moving across (so frames differ)."""
    folder.mkdir(parents=True)
    for t in range(frames):
        image = np.zeros((size[1], size[0], 3), np.uint8) + np.array(colour, np.uint8)
        image[:, 8 + 6 * t: 12 + 6 * t] = 250
        Image.fromarray(image).save(folder / f"{t:05d}.{ext}", quality=95)


COLOURS = [(200, 30, 30), (30, 200, 30), (30, 30, 200), (200, 200, 30), (30, 200, 200), (120, 60, 160)]


@pytest.fixture
def davis_tree(tmp_path):
    root = tmp_path / "DAVIS"
    for i, colour in enumerate(COLOURS):
        _write_video(root / "JPEGImages" / "480p" / f"video{i}", colour)
    return root


def test_davis_tree_loads_resizes_and_splits(davis_tree):
    train = make_distractor(f"davis:{davis_tree}", SIZE, "train")
    validation = make_distractor(f"davis:{davis_tree}", SIZE, "validation")
    assert (train.num_videos, validation.num_videos) == (4, 2)  # sorted: first 2/3 train
    assert not {e.name for e in train.entries} & {e.name for e in validation.entries}
    rng = np.random.default_rng(0)
    seen = set()
    for _ in range(4):
        vid = validation.reset(rng)
        seen.add(vid)
        frames = np.stack([validation.frame(t) for t in range(7)])
        assert frames.shape == (7, SIZE, SIZE, 3) and frames.dtype == np.uint8
        # The video's own colour survives the JPEG round trip and the resize (away from the bar).
        colour = COLOURS[4 + vid]
        assert np.abs(frames[0, :, -2].mean(0) - colour).max() < 25
        assert np.any(frames[0] != frames[1])
        assert np.array_equal(frames[2], frames[4]) and np.array_equal(frames[0], frames[6])  # ping-pong, 4 frames
    assert seen == {0, 1}


def test_davis_official_names_use_distracting_controls_split(tmp_path):
    for name in ("bear", "blackswan", "boat", "camel"):
        _write_video(tmp_path / "JPEGImages" / "480p" / name, (90, 90, 90), frames=1)
    videos = find_videos(tmp_path)
    assert [v.name for v in split_videos(videos, "train")] == ["bear", "boat"]
    assert [v.name for v in split_videos(videos, "validation")] == ["blackswan", "camel"]


def test_plain_folder_of_png_frame_folders_and_gif_files(tmp_path):
    _write_video(tmp_path / "a", (200, 30, 30), ext="png")
    _write_video(tmp_path / "b", (30, 200, 30), ext="png")
    frames = [Image.fromarray(np.full((20, 30, 3), 40 * t, np.uint8)) for t in range(1, 4)]
    frames[0].save(tmp_path / "c.gif", save_all=True, append_images=frames[1:], duration=40)
    videos = find_videos(tmp_path)
    assert [(v.name, bool(v.file)) for v in videos] == [("a", False), ("b", False), ("c", True)]
    source = make_distractor(f"davis:{tmp_path}", SIZE, "validation")
    assert [e.name for e in source.entries] == ["c"]
    source.reset(np.random.default_rng(0))
    assert [int(source.frame(t).mean()) for t in range(3)] == pytest.approx([40, 80, 120], abs=3)


@pytest.mark.skipif(any(importlib.util.find_spec(m) for m in ("av", "imageio_ffmpeg", "cv2")),
                    reason="a video reader is installed")
def test_video_files_without_a_reader_are_skipped_with_a_message(tmp_path):
    _write_video(tmp_path / "frames", (90, 90, 90))
    (tmp_path / "clip.mp4").write_bytes(b"not read")
    with pytest.warns(UserWarning, match="pip install av"):
        assert [v.name for v in find_videos(tmp_path)] == ["frames"]
    (tmp_path / "only").mkdir()
    (tmp_path / "only" / "clip.mp4").write_bytes(b"not read")
    with pytest.warns(UserWarning), pytest.raises(BadInput, match="no reader"):
        find_videos(tmp_path / "only")


@pytest.mark.parametrize("layout", ["missing", "empty", "no_frames"])
def test_davis_path_without_frames_is_bad_input(tmp_path, layout):
    root = tmp_path / "davis"
    if layout != "missing":
        (root / "JPEGImages" / "480p" / "bear").mkdir(parents=True)
    if layout == "no_frames":
        (root / "JPEGImages" / "480p" / "bear" / "notes.txt").write_text("no images here")
    with pytest.raises(BadInput) as err:
        make_distractor(f"davis:{root}", SIZE)
    assert str(err.value).startswith(
        f"no distractor frames found in {root}; expected {root}/JPEGImages/480p/<video>/*.jpg "
        f"or {root}/<video>/*.jpg|png")


def test_single_video_folder_has_no_validation_split(tmp_path):
    _write_video(tmp_path / "only", (90, 90, 90))
    assert make_distractor(f"davis:{tmp_path}", SIZE, "train").num_videos == 1
    with pytest.raises(BadInput, match="no validation videos"):
        make_distractor(f"davis:{tmp_path}", SIZE, "validation")


# -- compositing --------------------------------------------------------------------------------

def test_composite_replaces_exactly_the_key_pixels():
    frame = np.full((4, 5, 3), 7, np.uint8)
    frame[:2] = KEY_COLOUR
    frame[3, 0] = (255, 0, 254)  # nearly the key: must stay
    background = np.arange(60, dtype=np.uint8).reshape(4, 5, 3)
    out = composite(frame.copy(), background)
    assert np.array_equal(out[:2], background[:2])
    assert np.array_equal(out[2:], frame[2:])
    assert composite(frame, None) is frame
