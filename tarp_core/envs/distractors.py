"""Distractor backgrounds: moving videos shown behind the scene.

A `DistractorSpec` names a source:

- `images` (default): moving views (pan, zoom and drift) over the real photographs bundled
  with scikit-image, so a fresh machine has natural-image distractors with no download;
- `davis:<dir>`: a DAVIS-2017 tree (`<dir>/JPEGImages/480p/<video>/<frame>.jpg`), any folder of
  per-video frame folders, or a folder of video files (GIF always; mp4/avi/... when PyAV or
  imageio-ffmpeg is installed);
- `noise`: smooth random colour fields drifting across the frame;
- `none`: no distractor.

Any of them may end in `@<difficulty>` (`images@hard`, `davis:/data/DAVIS@0.25`, `none@easy`):
Distracting Control's difficulty scale, `easy`, `medium`, `hard` or a number in [0, 1]. Beyond the
background video it moves the camera and shifts the scene's colours (`scene_distractions.py`), and it
limits the videos a split shows as Distracting Control does (4 at easy, 8 at medium, all at hard).
Difficulty 0 (or no suffix) is the background video alone, exactly as before the scale existed. The
last `@` starts the difficulty, so a davis path holding an `@` needs an explicit suffix (`...@0`).

`make_distractor(spec, image_size, split)` returns a source with `reset(rng) -> background_id`
(a different video each episode; the id is the video's index within the split) and
`frame(t) -> (H, W, 3) uint8` (the t-th frame of that video, ping-ponging at its ends), or
`None` for `none`. Videos are built lazily and cached per process, so many envs share them.

Scenes are composited by colour key: the renderer paints the background one flat
`KEY_COLOUR`, and `composite` replaces exactly-key pixels by the video frame.
"""

from __future__ import annotations

import collections
import importlib.util
import threading
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, List, Optional, Sequence, Tuple, Union

import numpy as np

from tarp_core.errors import BadInput

KEY_COLOUR = (255, 0, 255)
SPEC_FORMS = ("images", "davis:<dir>", "noise", "none", "<spec>@easy|medium|hard|<0..1>")

# Distracting Control's difficulty scale and videos per split at each level: DIFFICULTY_SCALE and
# DIFFICULTY_NUM_VIDEOS in google-research/google-research, distracting_control/suite_utils.py.
DIFFICULTY_SCALE = {"easy": 0.1, "medium": 0.2, "hard": 0.3}
DIFFICULTY_NUM_VIDEOS = {"easy": 4, "medium": 8, "hard": None}  # None: every video of the split
DIFFICULTY_FORMS = "easy, medium, hard or a number in [0, 1]"
SPLITS = ("train", "validation")
VIDEO_FRAMES = 100  # frames per `images` video; ping-pong makes the period 198 agent steps
NOISE_VIDEOS = {"train": 60, "validation": 30}  # as many as DAVIS-2017's split
MAX_FILE_FRAMES = 200  # frames kept from one davis video (evenly subsampled beyond that)
FRAME_EXTENSIONS = (".jpg", ".jpeg", ".png")
VIDEO_EXTENSIONS = (".gif", ".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v")


# -- the spec ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class DistractorSpec:
    """Which background source to show (kind: images | davis | noise | none) and at which Distracting
    Control difficulty (a scale in [0, 1]; 0: the video alone)."""

    kind: str
    path: Optional[str] = None
    difficulty: float = 0.0

    @classmethod
    def parse(cls, text: Union[str, "DistractorSpec"]) -> "DistractorSpec":
        if isinstance(text, DistractorSpec):
            return text
        if not isinstance(text, str):
            raise BadInput(f"distractor spec must be a string, not {text!r}; accepted: {', '.join(SPEC_FORMS)}")
        value, difficulty = text.strip(), 0.0
        if "@" in value:
            value, _, level = value.rpartition("@")
            value, difficulty = value.strip(), parse_difficulty(level, text)
        if value in ("images", "noise", "none"):
            return cls(value, None, difficulty)
        if value.startswith("davis:") and value[len("davis:"):].strip():
            return cls("davis", value[len("davis:"):].strip(), difficulty)
        raise BadInput(f"unknown distractor spec {text!r}; accepted: {', '.join(SPEC_FORMS)}")

    def with_difficulty(self, level: Union[str, float, None]) -> "DistractorSpec":
        """This spec at difficulty `level` (a name or number); None keeps its own. A spec that already
        names a different difficulty is BadInput."""
        if level is None:
            return self
        difficulty = parse_difficulty(str(level), f"{self}@{level}")
        if self.difficulty and self.difficulty != difficulty:
            raise BadInput(f"the distractor spec {str(self)!r} names difficulty {self.level} and --difficulty says "
                           f"{level}: give it once")
        return DistractorSpec(self.kind, self.path, difficulty)

    @property
    def level(self) -> str:
        """The difficulty as a word where Distracting Control names it, else the number ('0': none)."""
        for name, scale in DIFFICULTY_SCALE.items():
            if self.difficulty == scale:
                return name
        return f"{self.difficulty:g}"

    @property
    def max_videos(self) -> Optional[int]:
        """How many videos of a split may show (None: all): Distracting Control's count at the level
        (easy 4, medium 8, hard all), a number taking the count of the first level at or above it."""
        if self.difficulty <= 0:
            return None
        for name, scale in DIFFICULTY_SCALE.items():
            if self.difficulty <= scale:
                return DIFFICULTY_NUM_VIDEOS[name]
        return None

    def __str__(self) -> str:
        base = f"davis:{self.path}" if self.kind == "davis" else self.kind
        # a path holding an "@" keeps an explicit difficulty, so that the string parses back to this spec
        return f"{base}@{self.level}" if self.difficulty or "@" in base else base


def parse_difficulty(level: str, text: Optional[str] = None) -> float:
    """`easy` | `medium` | `hard` | a number in [0, 1] -> the scale (Distracting Control's 0.1 / 0.2 / 0.3
    for the words). Anything else is BadInput naming the accepted values."""
    word = level.strip()
    if word in DIFFICULTY_SCALE:
        return DIFFICULTY_SCALE[word]
    try:
        value = float(word)
    except ValueError:
        value = float("nan")
    if not (0.0 <= value <= 1.0):  # also refuses nan and inf
        where = f" in distractor spec {text!r}" if text is not None and text != level else ""
        raise BadInput(f"bad distractor difficulty {level!r}{where}; accepted: {DIFFICULTY_FORMS}")
    return value + 0.0  # -0.0 -> 0.0


# -- compositing --------------------------------------------------------------------------------

_KEY = np.array(KEY_COLOUR, np.uint8)


def key_mask(frame: np.ndarray) -> np.ndarray:
    """(H, W) bool: the pixels of an (H, W, 3) uint8 frame that are exactly the key colour."""
    return (frame[..., 0] == _KEY[0]) & (frame[..., 1] == _KEY[1]) & (frame[..., 2] == _KEY[2])


def composite(frame: np.ndarray, background: Optional[np.ndarray]) -> np.ndarray:
    """Replace the key-coloured pixels of `frame` by `background`, in place; returns `frame`."""
    if background is None:
        return frame
    np.copyto(frame, background, where=key_mask(frame)[..., None])
    return frame


# -- a small per-process cache of built videos ----------------------------------------------------

class _VideoCache:
    """LRU of built videos (uint8 arrays), shared by every source in the process."""

    def __init__(self, max_bytes: int = 512 * 2**20):
        self.max_bytes = max_bytes
        self._items: "collections.OrderedDict[tuple, np.ndarray]" = collections.OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()

    def get(self, key: tuple, build: Callable[[], np.ndarray]) -> np.ndarray:
        with self._lock:
            if key in self._items:
                self._items.move_to_end(key)
                return self._items[key]
        value = build()
        value.setflags(write=False)  # shared between envs: nobody may paint on it
        with self._lock:
            if key not in self._items:
                self._items[key] = value
                self._bytes += value.nbytes
            while self._bytes > self.max_bytes and len(self._items) > 1:
                _, old = self._items.popitem(last=False)
                self._bytes -= old.nbytes
            return self._items[key]

    def clear(self) -> None:
        with self._lock:
            self._items.clear()
            self._bytes = 0


VIDEO_CACHE = _VideoCache()


# -- sources ------------------------------------------------------------------------------------

def _ping_pong(t: int, n: int) -> int:
    """Frame index at step t for a video of n frames played forward, backward, forward, ..."""
    if n == 1:
        return 0
    period = 2 * (n - 1)
    i = t % period
    return i if i < n else period - i


def _next_video(rng: np.random.Generator, num_videos: int, previous: int) -> int:
    """A random video index, never `previous` when there is a choice."""
    if num_videos > 1 and previous >= 0:
        pick = int(rng.integers(num_videos - 1))
        return pick + (pick >= previous)
    return int(rng.integers(num_videos))


class _VideoSource:
    """A split's list of videos; one is picked per episode and played frame by frame."""

    def __init__(self, spec: DistractorSpec, image_size: int, split: str, num_videos: int):
        self.spec = spec
        self.image_size = image_size
        self.split = split
        self.num_videos = num_videos
        self.background_id = -1
        self._video: Optional[np.ndarray] = None

    def reset(self, rng: np.random.Generator) -> int:
        """Pick the episode's video (never the previous episode's one); returns its id."""
        self.background_id = _next_video(rng, self.num_videos, self.background_id)
        self._video = self.video(self.background_id)
        return self.background_id

    def frame(self, t: int) -> np.ndarray:
        if self._video is None:
            raise RuntimeError("call reset(rng) before frame(t)")
        return self._video[_ping_pong(t, len(self._video))]

    def video(self, index: int) -> np.ndarray:
        """(T, H, W, 3) uint8 frames of video `index` of the split."""
        raise NotImplementedError


class NoDistractor:
    """`none`: the scene's own background; background_id is -1."""

    spec = DistractorSpec("none")
    num_videos = 0
    background_id = -1

    def reset(self, rng) -> int:
        return -1

    def frame(self, t: int) -> None:
        return None


# images: pan / zoom / drift over scikit-image's photographs ------------------------------------

def _skimage_photo(name: str) -> np.ndarray:
    from skimage import data

    if name == "motorcycle":
        image = data.stereo_motorcycle()[0]
    else:
        image = getattr(data, name)()
    image = np.asarray(image)
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    return np.ascontiguousarray(image[..., :3]).astype(np.uint8)


# Real photographs that ship inside scikit-image's wheel (checked to load offline). Every third
# one (by this order) is a validation video, so both splits hold colour scenes and grey textures.
PHOTOS = ("astronaut", "chelsea", "coffee", "rocket", "hubble_deep_field", "immunohistochemistry",
          "retina", "motorcycle", "grass", "gravel", "brick", "camera", "moon", "coins", "clock", "cell")
PHOTO_SPLITS = {
    "train": tuple(p for i, p in enumerate(PHOTOS) if i % 3 != 2),
    "validation": tuple(p for i, p in enumerate(PHOTOS) if i % 3 == 2),
}


def _resize(image: np.ndarray, height: int, width: int) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.fromarray(image).resize((width, height), Image.Resampling.LANCZOS))


def _bilinear_crops(image: np.ndarray, centres: np.ndarray, sides: np.ndarray, size: int) -> np.ndarray:
    """Square crops (centre (y, x), side in source pixels) of `image`, sampled to size x size."""
    h, w = image.shape[:2]
    grid = (np.arange(size) + 0.5) / size - 0.5  # sample positions across a unit window
    src = image.astype(np.float32)
    out = np.empty((len(sides), size, size, 3), np.uint8)
    for i, ((cy, cx), side) in enumerate(zip(centres, sides)):
        ys = np.clip(cy + grid * side, 0, h - 1.001)
        xs = np.clip(cx + grid * side, 0, w - 1.001)
        y0, x0 = ys.astype(np.int64), xs.astype(np.int64)
        fy, fx = (ys - y0)[:, None, None], (xs - x0)[None, :, None]
        a, b = src[y0][:, x0], src[y0][:, x0 + 1]
        c, d = src[y0 + 1][:, x0], src[y0 + 1][:, x0 + 1]
        top, bottom = a + (b - a) * fx, c + (d - c) * fx
        out[i] = np.clip(top + (bottom - top) * fy + 0.5, 0, 255).astype(np.uint8)
    return out


def photo_video(name: str, image_size: int, seed: int = 0, frames: int = VIDEO_FRAMES) -> np.ndarray:
    """A (frames, S, S, 3) video moving over one photograph: a smooth pan between two random
    points, a zoom in or out, and a small sinusoidal drift, all drawn from (seed, name)."""
    photo = _skimage_photo(name)
    # Work at about 2.5x the output size so a crop is only mildly downsampled (no aliasing).
    scale = 2.5 * image_size / min(photo.shape[:2])
    base = _resize(photo, max(1, round(photo.shape[0] * scale)), max(1, round(photo.shape[1] * scale)))
    h, w = base.shape[:2]
    rng = np.random.default_rng([seed, PHOTOS.index(name)])
    u = np.linspace(0.0, 1.0, frames)
    ease = u * u * (3 - 2 * u)
    zoom = np.array(sorted(rng.uniform(0.35, 0.8, 2)))[:: rng.choice([-1, 1])]
    sides = min(h, w) * (zoom[0] + (zoom[1] - zoom[0]) * ease)
    start, end = rng.uniform(0, 1, 2), rng.uniform(0, 1, 2)
    phase, cycles = rng.uniform(0, 2 * np.pi, 2), rng.integers(1, 3, 2)
    wobble = 0.08 * np.sin(2 * np.pi * cycles[None] * u[:, None] + phase[None])
    where = np.clip(start + (end - start) * ease[:, None] + wobble, 0, 1)  # in [0, 1] of the free room
    half = sides[:, None] / 2
    room = np.array([h, w])[None] - sides[:, None]
    centres = half + where * room
    return _bilinear_crops(base, centres, sides, image_size)


class ImageVideos(_VideoSource):
    def __init__(self, image_size: int, split: str, seed: int = 0):
        self.photos = PHOTO_SPLITS[split]
        self.seed = seed
        super().__init__(DistractorSpec("images"), image_size, split, len(self.photos))

    def video(self, index: int) -> np.ndarray:
        name = self.photos[index]
        return VIDEO_CACHE.get(("images", name, self.image_size, self.seed),
                               lambda: photo_video(name, self.image_size, self.seed))


# noise: drifting smooth colour fields -----------------------------------------------------------

def _smooth_periodic_field(rng: np.random.Generator, period: int, blob: float) -> np.ndarray:
    """(period, period, 3) uint8 smooth random colours that tile seamlessly (low-passed noise)."""
    white = rng.standard_normal((period, period, 3))
    f = np.fft.fftfreq(period)
    gain = np.exp(-0.5 * (f[:, None] ** 2 + f[None, :] ** 2) * (blob ** 2))
    field = np.fft.ifft2(np.fft.fft2(white, axes=(0, 1)) * gain[..., None], axes=(0, 1)).real
    field = (field - field.mean((0, 1))) / (field.std((0, 1)) + 1e-8)
    # Stay off 0 and 255 so no pixel can equal the key colour.
    return np.clip(128 + 45 * field, 8, 247).astype(np.uint8)


class NoiseVideos:
    """`noise`: two smooth random colour layers drifting in different directions over each other.
    Video `i` of a split is fixed by (seed, split, i); frames are computed on the fly."""

    def __init__(self, image_size: int, split: str, seed: int = 0):
        self.spec = DistractorSpec("noise")
        self.image_size = image_size
        self.split = split
        self.seed = seed
        self.num_videos = NOISE_VIDEOS[split]
        self.period = 2 * image_size
        self.background_id = -1
        self._layers = None

    def _layers_of(self, index: int) -> np.ndarray:
        rng = np.random.default_rng([self.seed, SPLITS.index(self.split), index])
        blob = self.period / rng.uniform(1.5, 4)  # a few blobs across the period
        layers = np.stack([_smooth_periodic_field(rng, self.period, blob) for _ in range(2)])
        # Tiled so that every window of the periodic field is a plain slice.
        return np.pad(layers, ((0, 0), (0, self.image_size), (0, self.image_size), (0, 0)), mode="wrap")

    def _velocity_of(self, index: int) -> np.ndarray:
        """(2, 2) pixels per step (dy, dx) of the two layers, in different directions."""
        rng = np.random.default_rng([self.seed, SPLITS.index(self.split), index, 1])
        speed = rng.uniform(0.6, 1.8, 2)
        angle = rng.uniform(0, 2 * np.pi) + np.array([0, rng.uniform(0.5, 1.5) * np.pi])
        return np.stack([speed * np.sin(angle), speed * np.cos(angle)], 1)

    def reset(self, rng: np.random.Generator) -> int:
        self.background_id = _next_video(rng, self.num_videos, self.background_id)
        index = self.background_id
        key = ("noise", self.split, index, self.image_size, self.seed)
        self._layers = VIDEO_CACHE.get(key, lambda: self._layers_of(index))
        self._velocity = self._velocity_of(index)
        return index

    def frame(self, t: int) -> np.ndarray:
        if self._layers is None:
            raise RuntimeError("call reset(rng) before frame(t)")
        s = self.image_size
        (ay, ax), (by, bx) = np.round(self._velocity * t).astype(np.int64) % self.period
        a = self._layers[0, ay:ay + s, ax:ax + s]
        b = self._layers[1, by:by + s, bx:bx + s]
        return ((a.astype(np.uint16) * 3 + b.astype(np.uint16) * 2) // 5).astype(np.uint8)


# davis: folders of frames or video files -------------------------------------------------------

# Distracting Control's split of DAVIS-2017 (its train and val sets, 60 and 30 videos).
DAVIS17_VALIDATION_VIDEOS = frozenset((
    "bike-packing", "blackswan", "bmx-trees", "breakdance", "camel", "car-roundabout", "car-shadow", "cows",
    "dance-twirl", "dog", "dogs-jump", "drift-chicane", "drift-straight", "goat", "gold-fish",
    "horsejump-high", "india", "judo", "kite-surf", "lab-coat", "libby", "loading", "mbike-trick",
    "motocross-jump", "paragliding-launch", "parkour", "pigs", "scooter-black", "shooting", "soapbox"))
DAVIS17_TRAINING_VIDEOS = frozenset((
    "bear", "bmx-bumps", "boat", "boxing-fisheye", "breakdance-flare", "bus", "car-turn", "cat-girl",
    "classic-car", "color-run", "crossing", "dance-jump", "dancing", "disc-jockey", "dog-agility",
    "dog-gooses", "dogs-scale", "drift-turn", "drone", "elephant", "flamingo", "hike", "hockey",
    "horsejump-low", "kid-football", "kite-walk", "koala", "lady-running", "lindy-hop", "longboard",
    "lucia", "mallard-fly", "mallard-water", "miami-surf", "motocross-bumps", "motorbike", "night-race",
    "paragliding", "planes-water", "rallye", "rhino", "rollerblade", "schoolgirls", "scooter-board",
    "scooter-gray", "sheep", "skate-park", "snowboard", "soccerball", "stroller", "stunt", "surf", "swing",
    "tennis", "tractor-sand", "train", "tuk-tuk", "upside-down", "varanus-cage", "walking"))


@dataclass(frozen=True)
class VideoEntry:
    name: str
    frames: Tuple[Path, ...] = ()  # a folder of frames ...
    file: Optional[Path] = None  # ... or one video file


def _no_frames(root: str, extra: str = "") -> BadInput:
    return BadInput(f"no distractor frames found in {root}; expected {root}/JPEGImages/480p/<video>/*.jpg "
                    f"or {root}/<video>/*.jpg|png{extra}")


def _video_file_reader_available(path: Path) -> bool:
    if path.suffix.lower() == ".gif":
        return True  # Pillow reads GIFs
    return any(importlib.util.find_spec(m) is not None for m in ("av", "imageio_ffmpeg", "cv2"))


def find_videos(root: Union[str, Path]) -> List[VideoEntry]:
    """The videos under a DAVIS tree or a folder of frame folders / video files, sorted by name."""
    root_path = Path(root).expanduser()
    if not root_path.is_dir():
        raise _no_frames(str(root), " (the directory does not exist)")
    base = root_path
    jpeg = root_path / "JPEGImages"
    if jpeg.is_dir():
        resolutions = sorted(p for p in jpeg.iterdir() if p.is_dir())
        base = jpeg / "480p" if (jpeg / "480p").is_dir() else (resolutions[0] if resolutions else jpeg)
    videos, unreadable = [], []
    for entry in sorted(base.iterdir()):
        if entry.is_dir():
            frames = tuple(sorted(f for f in entry.iterdir() if f.suffix.lower() in FRAME_EXTENSIONS))
            if frames:
                videos.append(VideoEntry(entry.name, frames=frames))
        elif entry.suffix.lower() in VIDEO_EXTENSIONS:
            if _video_file_reader_available(entry):
                videos.append(VideoEntry(entry.stem, file=entry))
            else:
                unreadable.append(entry.name)
    if unreadable:
        warnings.warn(f"skipping {len(unreadable)} video file(s) in {base} (e.g. {unreadable[0]}): no video "
                      "reader installed; `pip install av` to read them, or extract their frames to folders")
    if not videos:
        raise _no_frames(str(root), f" ({len(unreadable)} video files skipped: no reader)" if unreadable else "")
    return videos


def split_videos(videos: Sequence[VideoEntry], split: str) -> List[VideoEntry]:
    """Distracting Control's DAVIS-2017 split when the videos carry DAVIS-2017 names; otherwise the
    sorted videos' first two thirds train and the rest validation (60/30 for 90 videos)."""
    names = {v.name for v in videos}
    if names & (DAVIS17_TRAINING_VIDEOS | DAVIS17_VALIDATION_VIDEOS):
        wanted = DAVIS17_TRAINING_VIDEOS if split == "train" else DAVIS17_VALIDATION_VIDEOS
        return [v for v in videos if v.name in wanted]
    n_train = max(1, round(len(videos) * 2 / 3)) if len(videos) > 1 else 1
    return list(videos[:n_train]) if split == "train" else list(videos[n_train:])


def _square(image, size: int) -> np.ndarray:
    """A PIL image centre-cropped to a square and resized to size x size RGB."""
    from PIL import Image

    image = image.convert("RGB")
    w, h = image.size
    side = min(w, h)
    box = ((w - side) // 2, (h - side) // 2, (w - side) // 2 + side, (h - side) // 2 + side)
    return np.asarray(image.resize((size, size), Image.Resampling.LANCZOS, box=box, reducing_gap=2.0))


def _keep(n: int) -> np.ndarray:
    return np.linspace(0, n - 1, min(n, MAX_FILE_FRAMES)).round().astype(int)


def load_video(entry: VideoEntry, image_size: int) -> np.ndarray:
    """(T, S, S, 3) uint8 frames of one video, centre-cropped and resized."""
    from PIL import Image

    if entry.frames:
        frames = []
        for i in _keep(len(entry.frames)):
            with Image.open(entry.frames[i]) as image:
                image.draft("RGB", (2 * image_size, 2 * image_size))  # JPEG: decode at reduced scale
                frames.append(_square(image, image_size))
        return np.stack(frames)
    import imageio.v3 as iio

    frames = [_square(Image.fromarray(np.asarray(f)[..., :3] if np.ndim(f) == 3 else np.asarray(f)), image_size)
              for f in iio.imiter(entry.file)]
    if not frames:
        raise BadInput(f"video file {entry.file} holds no frames")
    return np.stack(frames)[_keep(len(frames))]


class FolderVideos(_VideoSource):
    def __init__(self, spec: DistractorSpec, image_size: int, split: str):
        self.root = str(Path(spec.path).expanduser().resolve())
        self.entries = split_videos(find_videos(spec.path), split)
        if not self.entries:
            raise BadInput(f"no {split} videos in {spec.path}: a split needs at least one video "
                           f"(the train/validation split takes 2/3 and 1/3 of the sorted videos)")
        super().__init__(spec, image_size, split, len(self.entries))

    def video(self, index: int) -> np.ndarray:
        entry = self.entries[index]
        return VIDEO_CACHE.get(("davis", self.root, entry.name, self.image_size),
                               lambda: load_video(entry, self.image_size))


# -- the factory --------------------------------------------------------------------------------

def make_distractor(spec: Union[str, DistractorSpec], image_size: int, split: str = "train", seed: int = 0):
    """The background source for `spec`. `split` picks the train or validation videos;
    `seed` fixes the procedural content (motion of `images` videos, `noise` fields), so the same
    (spec, split, seed) gives the same video for a background_id in every process."""
    spec = DistractorSpec.parse(spec)
    if split not in SPLITS:
        raise BadInput(f"unknown distractor split {split!r}; accepted: {', '.join(SPLITS)}")
    if spec.kind == "none":
        source = NoDistractor()
    elif spec.kind == "images":
        source = ImageVideos(image_size, split, seed)
    elif spec.kind == "noise":
        source = NoiseVideos(image_size, split, seed)
    else:
        source = FolderVideos(spec, image_size, split)
    if spec.difficulty:
        source.spec = spec  # the full spec, difficulty included, is what the source shows
        if spec.max_videos is not None:  # the split's first videos, as Distracting Control takes them
            source.num_videos = min(source.num_videos, spec.max_videos)
    return source
