"""Minari datasets in and out: one tarp dataset file <-> one Minari dataset (needs `pip install 'tarp[minari]'`).

    export_minari("datasets/dmc/walk-expert.h5", root="minari")   # -> minari/tarp/dmc/walk-expert-v0/
    import_minari("tarp/dmc/walk-expert-v0", out_dir="datasets")   # tarp_core.runs.minari_import; MINARI_DATASETS_PATH names the root

A Minari dataset (minari 0.5) is the folder `<root>/<namespace>/<name>-v<N>/data/` holding
`metadata.json` (the dataset id, the serialised observation and action spaces, counts, ...) and
`main_data.hdf5` with one group `episode_<n>` (no padding) per episode: `observations` (T+1, ...),
`actions` (T, ...), `rewards`, `terminations`, `truncations` (T,) and an `infos` group of (T+1, ...)
arrays. Everything is written and read with minari's own API (`create_dataset_from_buffers`,
`MinariDataset`), so `minari.load_dataset(id)` loads what tarp exports. tarp writes images raw
(`jpeg_encoding=False`: Minari's default JPEG is lossy), so tarp -> Minari -> tarp is lossless.

Export: observations are tarp's single frames, Box(0, 255, (H, W, C), uint8); actions Box (float32)
or Discrete (int64); infos `state`, `background_id` and `success` (when the file has it); rewards
are zeros for demonstration-only data; each episode's reset seed is the episode's Minari seed; the
tarp file's attributes are kept whole under the metadata key "tarp".

Import: the observations must be images that fit the suite: (H, W, C) frames (or (H, W) grey when
the suite has one channel), or tarp-style channels-first stacks (frame_stack*C, H, W), oldest
first, as a DataCollector around a tarp env records them (the newest frame of each is kept, after
checking that the stacks are that). H = W = the expected image size: the "tarp" metadata's, or the
suite's, or the caller's `image_size`. infos `state` (else a 0-column state), `background_id`
(else -1) and `success` or `is_success` are kept. A dataset tarp exported comes back with its
attributes; any other gets suite, task, policy "minari:<id>", supervision "rewards".
"""

from __future__ import annotations

import json
import os
import re
import shutil
import warnings
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from tarp_core.data.hdf5 import DatasetWriter, Episode, open_dataset
from tarp_core.errors import BadInput
from tarp_core.paths import inside, safe_name
from tarp_core.progress import ProgressFn, no_progress

INSTALL_HINT = "Minari datasets need the minari package, which is not installed: pip install 'tarp[minari]'"
TARP_KEY = "tarp"  # metadata.json key holding the tarp file's attributes
WRITER_ATTRS = ("format_version", "tarp_version", "total_episodes", "total_steps")  # DatasetWriter sets these
ID_FORM = "NAMESPACE/NAME-vN, e.g. tarp/dmc/walk-expert-v0"


def require_minari():
    try:
        import minari
    except ImportError:
        raise BadInput(INSTALL_HINT) from None
    return minari


@contextmanager
def _datasets_root(root):
    """minari reads its root folder from MINARI_DATASETS_PATH: point it at `root` for the block."""
    saved = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        yield
    finally:
        if saved is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = saved


def _safe(text: str) -> str:
    return re.sub(r"[^-\w]", "_", str(text))


def default_dataset_id(attrs: dict) -> str:
    """`tarp/<suite>/<task>-<policy>-v0`, each part made Minari-safe (gym:CartPole-v1 -> gym_CartPole-v1)."""
    from tarp_core.data.datasets import policy_name

    return f"tarp/{_safe(attrs['suite'])}/{_safe(attrs['task'])}-{_safe(policy_name(attrs['policy']))}-v0"


def check_dataset_id(dataset_id: str) -> str:
    from minari.dataset.minari_dataset import parse_dataset_id

    try:
        parse_dataset_id(dataset_id)
    except (ValueError, TypeError):  # TypeError: no -vN (minari needs a version)
        raise BadInput(f"bad Minari dataset id {dataset_id!r}; expected {ID_FORM}") from None
    return dataset_id


def _action_space(space: dict):
    import gymnasium as gym

    if space["type"] == "discrete":
        return gym.spaces.Discrete(int(space["n"]))
    shape = tuple(int(s) for s in space["shape"])
    low = np.asarray(space["low"], np.float32).reshape(shape)
    high = np.asarray(space["high"], np.float32).reshape(shape)
    return gym.spaces.Box(low, high, shape, np.float32)


# ---------------------------------------------------------------------------------------------
# export

def export_minari(path, root, dataset_id: Optional[str] = None, progress: ProgressFn = no_progress) -> dict:
    """Write the tarp file `path` as the Minari dataset `dataset_id` under the folder `root`.

    Returns {"path", "dataset_id", "folder", "episodes", "steps"}. BadInput when the file is not a
    valid tarp file, the id is malformed or the dataset exists already.
    """
    import gymnasium as gym

    minari = require_minari()
    from minari.data_collector import EpisodeBuffer

    root = Path(root).resolve()  # minari joins relative data paths twice
    with open_dataset(path) as ds:
        attrs = dict(ds.attrs)
        dataset_id = check_dataset_id(dataset_id or default_dataset_id(attrs))
        folder = root / dataset_id
        if folder.exists():
            raise BadInput(f"{folder} exists already: the Minari dataset {dataset_id} is there; give another "
                           f"--id (a new version, e.g. -v1) or remove it")
        observation_space = gym.spaces.Box(0, 255, ds.image_shape, np.uint8)
        action_space = _action_space(attrs["action_space"])
        phase = f"export {Path(path).name}"
        progress(phase, 0, ds.num_episodes)

        def buffers():  # one episode in memory at a time: minari writes each as it comes
            for index in range(ds.num_episodes):
                ep = ds.episode(index)
                infos = {"state": ep.states, "background_id": ep.background_ids}
                if ep.successes is not None:
                    infos["success"] = ep.successes
                rewards = ep.rewards if ep.rewards is not None else np.zeros(ep.num_steps, np.float32)
                yield EpisodeBuffer(seed=ep.seed, observations=ep.observations, actions=ep.actions, rewards=rewards,
                                    terminations=ep.terminations, truncations=ep.truncations, infos=infos)
                progress(phase, index + 1, ds.num_episodes)

        from tarp_core import __version__

        description = (f"tarp dataset: suite {attrs['suite']}, task {attrs['task']}, policy {attrs['policy']}, "
                       f"supervision {attrs['supervision']}; observations are single (H, W, C) frames (stack "
                       f"{attrs.get('frame_stack', 'k')} of them, oldest first, for tarp's encoders); infos hold "
                       f"the oracle state and the distractor background id; the file's attributes are under "
                       f"metadata key {TARP_KEY!r}")
        root.mkdir(parents=True, exist_ok=True)
        with _datasets_root(root), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # minari warns about every optional field left out (eval env, ...)
            try:
                dataset = minari.create_dataset_from_buffers(
                    dataset_id, buffers(), observation_space=observation_space, action_space=action_space,
                    algorithm_name=str(attrs["policy"]), author="tarp", description=description,
                    requirements=[f"tarp=={__version__}"], data_format="hdf5", jpeg_encoding=False)
                dataset.storage.update_metadata({TARP_KEY: json.loads(json.dumps(attrs))})
            except BaseException as err:  # no half-written dataset stays behind (the folder was not there before)
                shutil.rmtree(folder, ignore_errors=True)
                if isinstance(err, ValueError):
                    raise BadInput(f"{dataset_id}: minari refused the dataset: {err}") from None
                raise
        return {"path": str(path), "dataset_id": dataset_id, "folder": str(folder), "episodes": ds.num_episodes,
                "steps": ds.num_steps}


# ---------------------------------------------------------------------------------------------
# import

@dataclass
class ImportResult:
    path: Path
    dataset_id: str
    suite: str
    task: str
    policy: str
    supervision: str
    episodes: int
    steps: int
    has_state: bool

    def as_dict(self) -> dict:
        d = asdict(self)
        d["path"] = str(self.path)
        return d


def _data_folder(source: str) -> Path:
    """The `data` folder (the one holding metadata.json) of a dataset folder, a data folder or an id."""
    from minari.storage.datasets_root_dir import get_dataset_path

    candidate = Path(source)
    if candidate.is_dir():
        for folder in (candidate, candidate / "data"):
            if (folder / "metadata.json").is_file():
                return folder
        raise BadInput(f"{source} is a folder but not a Minari dataset (no metadata.json in it or in its data/)")
    if candidate.exists():
        raise BadInput(f"{source} is a file; give a Minari dataset id ({ID_FORM}) or its folder")
    root = os.environ.get("MINARI_DATASETS_PATH")
    where = f"MINARI_DATASETS_PATH={root}" if root else "~/.minari/datasets (set MINARI_DATASETS_PATH for another)"
    check_dataset_id(source)
    folder = get_dataset_path(source) / "data"
    if not (folder / "metadata.json").is_file():
        raise BadInput(f"no Minari dataset {source} in {where}; export one with tarp datasets export --minari, "
                       f"or give its folder")
    return folder


def _image_layout(space, image_size: int, channels: int, frame_stack: int, what: str) -> str:
    """"frames" (H, W, C) / "grey" (H, W) / "stacks" (k*C, H, W); BadInput when the images do not fit."""
    import gymnasium as gym

    if not (isinstance(space, gym.spaces.Box) and space.dtype == np.uint8 and len(space.shape) in (2, 3)):
        raise BadInput(f"{what} has no image observations (observation space {space}); tarp imports uint8 "
                       f"images: (H, W, C) frames or (frame_stack*C, H, W) stacks")
    shape, size = tuple(space.shape), image_size
    if shape == (size, size, channels):
        return "frames"
    if channels == 1 and shape == (size, size):
        return "grey"
    if shape == (frame_stack * channels, size, size):
        return "stacks"
    raise BadInput(f"{what} has frames of shape {shape}, which do not fit: expected ({size}, {size}, {channels}) "
                   f"frames or ({frame_stack * channels}, {size}, {size}) stacks of {frame_stack} (image size "
                   f"{size}, {channels} channel{'s' if channels > 1 else ''}; --set env.image_size=N / "
                   f"env.frame_stack=K for another size)")


def _newest_frames(stacks: np.ndarray, frame_stack: int, channels: int, what: str) -> np.ndarray:
    """The (T+1, H, W, C) frames of tarp-style stacks, after checking that the stacks are those frames."""
    k, c = frame_stack, channels
    frames = stacks[:, -c:]  # (T+1, C, H, W)
    for t in range(stacks.shape[0]):
        expected = np.concatenate([frames[max(t - k + 1 + i, 0)] for i in range(k)])
        if not np.array_equal(stacks[t], expected):
            raise BadInput(f"{what}: observation {t} is not a stack of the episode's frames, oldest first "
                           f"(the reset's frame repeated); tarp imports such stacks or single frames")
    return np.ascontiguousarray(frames.transpose(0, 2, 3, 1))


def _info(infos: dict, keys, frames: int, what: str) -> Optional[np.ndarray]:
    for key in keys:
        if key in infos:
            value = np.asarray(infos[key])
            if value.shape[:1] != (frames,):
                raise BadInput(f"{what}: infos/{key} has {value.shape[0] if value.ndim else 0} rows, expected "
                               f"{frames} (one per observation)")
            return value
    return None


def _episode(data, seed, layout: str, frame_stack: int, channels: int, discrete: bool, supervision: str,
             what: str) -> Episode:
    obs = np.asarray(data.observations)
    if layout == "grey":
        obs = obs[..., None]
    elif layout == "stacks":
        obs = _newest_frames(obs, frame_stack, channels, what)
    frames = obs.shape[0]
    infos = data.infos or {}
    state = _info(infos, ("state",), frames, what)
    background = _info(infos, ("background_id",), frames, what)
    success = _info(infos, ("success", "is_success"), frames, what)
    actions = np.asarray(data.actions)
    actions = actions.astype(np.int64).reshape(-1) if discrete else actions.astype(np.float32)
    return Episode(
        observations=np.ascontiguousarray(obs, np.uint8),
        actions=actions,
        rewards=np.asarray(data.rewards, np.float32) if supervision == "rewards" else None,
        terminations=np.asarray(data.terminations, bool),
        truncations=np.asarray(data.truncations, bool),
        states=(np.zeros((frames, 0), np.float32) if state is None
                else np.asarray(state, np.float32).reshape(frames, -1)),
        background_ids=(np.full(frames, -1, np.int32) if background is None else background.astype(np.int32)),
        seed=None if seed is None else int(seed),
        successes=None if success is None else success.astype(np.float32),
    )


@dataclass
class MinariSource:
    """A Minari dataset opened for import, with what it says about where it came from."""

    folder: Path
    dataset: object          # minari.MinariDataset
    metadata: dict
    dataset_id: str
    tarp_attrs: Optional[dict]  # the attributes of the tarp file it was exported from, if it was
    env_id: Optional[str]       # the gymnasium env that recorded it, if it names one

    @property
    def what(self) -> str:
        return f"Minari dataset {self.dataset_id}"

    def suite_name(self) -> Optional[str]:
        """The suite its frames belong to, as far as it says: tarp's, else gym:<env id>."""
        if self.tarp_attrs:
            return self.tarp_attrs["suite"]
        return f"gym:{self.env_id}" if self.env_id else None

    def task_for(self, suite: str) -> Optional[str]:
        return self.tarp_attrs["task"] if self.tarp_attrs and self.tarp_attrs["suite"] == suite else None


def open_minari(source: str) -> MinariSource:
    """The Minari dataset `source` (an id under MINARI_DATASETS_PATH, or its folder); BadInput when minari
    cannot read it."""
    minari = require_minari()
    folder = _data_folder(source)
    try:
        dataset = minari.MinariDataset(folder)
        metadata = dataset.storage.metadata
    except (ValueError, KeyError, OSError, AssertionError) as err:
        raise BadInput(f"{folder}: minari cannot read it: {err}") from None
    env_spec = dataset.env_spec
    return MinariSource(folder, dataset, metadata, str(metadata.get("dataset_id", source)),
                        metadata.get(TARP_KEY), env_spec.id if env_spec is not None else None)


def write_import(src: MinariSource, spec, task: str, out_dir="datasets", out_path=None,
                 env_options: Optional[dict] = None, force: bool = False,
                 progress: ProgressFn = no_progress) -> ImportResult:
    """Write `src` as one tarp file of suite `spec` (a tarp_core.envs Suite, resolved by the caller: the
    data layer does not read the env registry) and `task`.

    The file goes to `out_path`, or `<out_dir>/<suite>/<task>-<policy>.h5` (a file tarp exported gets
    the name collect gave it; any other `<task>-minari-<id>.h5`). `env_options` (image_size,
    frame_stack) replace the expected image size and frame stack. BadInput (one line) for a dataset
    without images, frames that do not fit the suite, or an existing file without `force`.
    """
    import gymnasium as gym

    from tarp_core.data.datasets import dataset_path

    dataset, metadata, dataset_id, what, tarp_attrs = src.dataset, src.metadata, src.dataset_id, src.what, src.tarp_attrs
    own = bool(tarp_attrs) and tarp_attrs["suite"] == spec.name and tarp_attrs["task"] == task
    options = dict(env_options or {})
    image_size = int(options.get("image_size", tarp_attrs["image_shape"][0] if own else spec.image_size))
    frame_stack = int(options.get("frame_stack", tarp_attrs.get("frame_stack", spec.frame_stack) if own
                                  else spec.frame_stack))
    layout = _image_layout(dataset.observation_space, image_size, spec.channels, frame_stack, what)

    action_space = dataset.action_space
    if not isinstance(action_space, (gym.spaces.Box, gym.spaces.Discrete)):
        raise BadInput(f"{what} has actions {action_space}; tarp takes Box or Discrete actions")
    discrete = isinstance(action_space, gym.spaces.Discrete)
    if own:
        attrs = {k: v for k, v in tarp_attrs.items() if k not in WRITER_ATTRS}
        attrs["image_shape"] = tuple(attrs["image_shape"])
    else:
        from tarp_core.data.hdf5 import action_space_dict

        attrs = {"suite": spec.name, "task": task, "policy": f"minari:{dataset_id}", "seed": 0,
                 "image_shape": (image_size, image_size, spec.channels), "action_space": action_space_dict(
                     gym.spaces.Box(action_space.low, action_space.high, action_space.shape, np.float32)
                     if not discrete else action_space),
                 "distractors": "none", "supervision": "rewards", "frame_stack": frame_stack,
                 "action_repeat": spec.action_repeat, "source": f"minari:{dataset_id}",
                 "minari_version": str(metadata.get("minari_version", ""))}
    supervision = attrs["supervision"]

    if out_path is not None:
        path = Path(out_path)
    elif own:
        path = dataset_path(out_dir, spec.name, task, attrs["policy"])
    else:
        name = f"{safe_name(task)}-minari-{_safe(dataset_id)}.h5"
        path = inside(out_dir, Path(out_dir) / safe_name(spec.name) / name)
    if path.exists() and not force:
        raise BadInput(f"{path} already exists; pass --force to overwrite it (or --out another file)")

    seeds = [m.get("seed") for m in dataset.storage.get_episode_metadata(dataset.episode_indices)]
    total = len(dataset)
    if total == 0:
        raise BadInput(f"{what} holds no episodes")
    phase = f"import {dataset_id}"
    progress(phase, 0, total)
    has_state = False
    writer = DatasetWriter(path, attrs)
    try:
        for i, data in enumerate(dataset.iterate_episodes()):
            ep = _episode(data, seeds[i], layout, frame_stack, spec.channels, discrete, supervision,
                          f"{what}, episode {data.id}")
            has_state = ep.states.shape[1] > 0
            try:
                writer.add_episode(ep)
            except ValueError as err:
                raise BadInput(f"{what}, episode {data.id}: {err}") from None
            progress(phase, i + 1, total)
    except BaseException:  # an import is redone, not resumed: leave no partial file behind
        writer.abort()
        writer.partial_path.unlink(missing_ok=True)
        raise
    writer.close()
    with open_dataset(path) as ds:
        episodes, steps = ds.num_episodes, ds.num_steps
    return ImportResult(path=path, dataset_id=dataset_id, suite=spec.name, task=task, policy=attrs["policy"],
                        supervision=supervision, episodes=episodes, steps=steps, has_state=has_state)
