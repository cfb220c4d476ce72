"""The tarp dataset file: one HDF5 file per (suite, task, policy), Minari's episode layout.

```
/episode_00000/observations        (T+1, H, W, C) uint8   single frames, one chunk per frame
/episode_00000/actions             (T, A) float32 | (T,) int64
/episode_00000/rewards             (T,) float32           absent when supervision is "demonstrations"
/episode_00000/terminations        (T,) bool
/episode_00000/truncations         (T,) bool
/episode_00000/infos/state         (T+1, S) float32
/episode_00000/infos/background_id (T+1,) int32
/episode_00000/infos/success       (T+1,) float32 | uint8  optional: the env's success flag per frame
```
`infos/success` is written when the env reports `info["success"]` (metaworld, driving); a file
without it is as valid, but within one file every episode has it or none does. An episode
succeeded when any of its frames has a nonzero flag.
File attributes: see REQUIRED_ATTRS. Frames are compressed with LZF: lossless and, measured on
64x64 walker frames with a photo background, about twice as fast as gzip level 1 both to write
(13.6k vs 7.2k frames/s) and to read (25k vs 16k frames/s) for a 10% larger file (ratio 1.58 vs 1.72).

A file is written as `<name>.partial`; each finished episode is flushed and counted in the file's
`total_episodes` attribute, so an interrupted file keeps its finished episodes and a resumed writer
drops any trailing group that was not counted. `close()` renames the file to its final name.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, List, Optional

import h5py
import numpy as np

from tarp_core.diskspace import ensure_space
from tarp_core.errors import BadInput

FORMAT_VERSION = 1
PARTIAL_SUFFIX = ".partial"
SUPERVISION = ("rewards", "demonstrations")
FRAME_COMPRESSION = {"compression": "lzf"}
SUCCESS_DTYPES = (np.dtype(np.float32), np.dtype(np.uint8))  # infos/success (optional)

# Attributes the caller provides (the writer adds format_version, tarp_version and the counts).
USER_ATTRS = ("suite", "task", "policy", "seed", "image_shape", "action_space", "distractors", "supervision")
REQUIRED_ATTRS = ("format_version",) + USER_ATTRS + ("total_episodes", "total_steps", "tarp_version")
_JSON_LIST_ATTR = "json_attrs"  # names of the attributes stored as JSON text
_EPISODE_NAME = re.compile(r"^episode_(\d{5,})$")


def episode_name(index: int) -> str:
    return f"episode_{index:05d}"


@dataclass
class Episode:
    """One episode's arrays; `seed` is the seed the environment was reset with (if known)."""

    observations: np.ndarray            # (T+1, H, W, C) uint8
    actions: np.ndarray                 # (T, A) float32 or (T,) int64
    rewards: Optional[np.ndarray]       # (T,) float32, None for demonstration-only data
    terminations: np.ndarray            # (T,) bool
    truncations: np.ndarray             # (T,) bool
    states: np.ndarray                  # (T+1, S) float32
    background_ids: np.ndarray          # (T+1,) int32
    seed: Optional[int] = None
    successes: Optional[np.ndarray] = None  # (T+1,) float32, None when the env reports no success

    @property
    def succeeded(self) -> Optional[bool]:
        """Whether any frame's success flag is set; None without success data."""
        return None if self.successes is None else bool(np.any(self.successes))

    @property
    def num_steps(self) -> int:
        return int(self.actions.shape[0])

    @property
    def episode_return(self) -> Optional[float]:
        return None if self.rewards is None else float(np.sum(self.rewards, dtype=np.float64))


def action_space_dict(space) -> dict:
    """The JSON-able description of a gymnasium Box or Discrete action space."""
    import gymnasium as gym

    if isinstance(space, gym.spaces.Discrete):
        return {"type": "discrete", "n": int(space.n)}
    if isinstance(space, gym.spaces.Box):
        return {"type": "box", "shape": list(space.shape), "low": np.asarray(space.low, float).ravel().tolist(),
                "high": np.asarray(space.high, float).ravel().tolist()}
    raise ValueError(f"unsupported action space {space!r} (Box or Discrete)")


# ---------------------------------------------------------------------------------------------
# attributes

def _encode_attrs(attrs: dict) -> dict:
    """Python values -> HDF5 attribute values; dicts and lists of non-numbers become JSON text."""
    out, json_names = {}, []
    for key, value in attrs.items():
        if key == "image_shape":
            out[key] = np.asarray(value, dtype=np.int64)
        elif isinstance(value, (dict, list, tuple)) or value is None:
            out[key] = json.dumps(value)
            json_names.append(key)
        elif isinstance(value, (bool, np.bool_)):
            out[key] = bool(value)
        else:
            out[key] = value
    out[_JSON_LIST_ATTR] = json.dumps(sorted(json_names))
    return out


def _decode_attrs(raw) -> dict:
    json_names = set(json.loads(_as_str(raw[_JSON_LIST_ATTR]))) if _JSON_LIST_ATTR in raw else set()
    out = {}
    for key, value in raw.items():
        if key == _JSON_LIST_ATTR:
            continue
        if isinstance(value, (bytes, str)):
            value = _as_str(value)
            if key in json_names or key == "action_space":
                value = json.loads(value)
        elif key == "image_shape":
            value = tuple(int(v) for v in np.asarray(value).ravel())
        elif isinstance(value, np.generic):
            value = value.item()
        elif isinstance(value, np.ndarray):
            value = value.tolist()
        out[key] = value
    return out


def _as_str(value) -> str:
    return value.decode() if isinstance(value, bytes) else str(value)


def _check_user_attrs(attrs: dict) -> None:
    missing = [k for k in USER_ATTRS if k not in attrs]
    if missing:
        raise ValueError(f"dataset attributes missing: {', '.join(missing)}")
    if attrs["supervision"] not in SUPERVISION:
        raise ValueError(f"supervision must be one of {SUPERVISION}, not {attrs['supervision']!r}")
    if len(tuple(attrs["image_shape"])) != 3:
        raise ValueError(f"image_shape must be (H, W, C), not {attrs['image_shape']!r}")
    kind = dict(attrs["action_space"]).get("type")
    if kind not in ("box", "discrete"):
        raise ValueError(f"action_space type must be 'box' or 'discrete', not {kind!r}")


# ---------------------------------------------------------------------------------------------
# validation (shared by the reader and the writer)

def _expected_actions(action_space: dict, steps: int):
    if action_space["type"] == "discrete":
        return (steps,), np.dtype(np.int64)
    return (steps,) + tuple(int(s) for s in action_space["shape"]), np.dtype(np.float32)


def _episode_problem(name: str, shapes: dict, attrs: dict, state_dim: Optional[int],
                     has_success: Optional[bool] = None) -> Optional[str]:
    """What is wrong with one episode, from its arrays' {key: (shape, dtype)}; None if nothing.

    `has_success` is whether earlier episodes carry infos/success (None: no earlier episode).
    """
    has_rewards = attrs["supervision"] == "rewards"
    needed = ["observations", "actions", "terminations", "truncations", "infos/state", "infos/background_id"]
    if has_rewards:
        needed.insert(2, "rewards")
    for key in needed:
        if key not in shapes:
            return f"{name}: missing {key}"
    if not has_rewards and "rewards" in shapes:
        return f"{name}: has rewards but the file's supervision is 'demonstrations'"

    obs_shape, obs_dtype = shapes["observations"]
    image_shape = tuple(attrs["image_shape"])
    if obs_dtype != np.uint8:
        return f"{name}/observations has dtype {obs_dtype} (expected uint8)"
    if len(obs_shape) != 4 or tuple(obs_shape[1:]) != image_shape:
        return (f"{name}/observations has shape {tuple(obs_shape)} "
                f"(expected (T+1, {', '.join(map(str, image_shape))}))")
    frames = obs_shape[0]
    if frames < 1:
        return f"{name}/observations has no frames"
    steps = frames - 1

    act_shape, act_dtype = _expected_actions(attrs["action_space"], steps)
    per_step = [("actions", act_shape, act_dtype)]
    if has_rewards:
        per_step.append(("rewards", (steps,), np.dtype(np.float32)))
    per_step += [("terminations", (steps,), np.dtype(bool)), ("truncations", (steps,), np.dtype(bool))]
    for key, shape, dtype in per_step:
        got_shape, got_dtype = shapes[key]
        if got_shape[:1] != shape[:1]:
            rows = got_shape[0] if got_shape else 0
            return f"{name}/{key} has {rows} rows but observations has {frames} frames (expected {rows + 1})"
        if tuple(got_shape) != shape:
            return f"{name}/{key} has shape {tuple(got_shape)} (expected {shape})"
        if got_dtype != dtype:
            return f"{name}/{key} has dtype {got_dtype} (expected {dtype})"

    per_frame = [("infos/state", np.dtype(np.float32), 2), ("infos/background_id", np.dtype(np.int32), 1)]
    for key, dtype, ndim in per_frame:
        got_shape, got_dtype = shapes[key]
        if got_shape[:1] != (frames,):
            rows = got_shape[0] if got_shape else 0
            return (f"{name}/{key} has {rows} rows but observations has {frames} frames "
                    f"(expected one row per frame)")
        if len(got_shape) != ndim:
            return f"{name}/{key} has shape {tuple(got_shape)} (expected {ndim} dimensions)"
        if got_dtype != dtype:
            return f"{name}/{key} has dtype {got_dtype} (expected {dtype})"
    if has_success is not None and has_success != ("infos/success" in shapes):
        return (f"{name}: {'missing' if has_success else 'has'} infos/success, "
                f"which earlier episodes {'have' if has_success else 'do not have'}")
    if "infos/success" in shapes:
        got_shape, got_dtype = shapes["infos/success"]
        if tuple(got_shape) != (frames,):
            return f"{name}/infos/success has shape {tuple(got_shape)} (expected ({frames},), one flag per frame)"
        if got_dtype not in SUCCESS_DTYPES:
            return f"{name}/infos/success has dtype {got_dtype} (expected float32 or uint8)"
    got_state_dim = shapes["infos/state"][0][1]
    if state_dim is not None and got_state_dim != state_dim:
        return f"{name}/infos/state has {got_state_dim} columns but earlier episodes have {state_dim}"
    return None


def _unstored_frames(name: str, group: h5py.Group) -> Optional[str]:
    """What is wrong when an episode declares more frames than it stores (HDF5 lets a dataset's shape
    promise frames that were never written: a 228 KB file declaring 1,000,000 frames); None if nothing."""
    obs = group["observations"]
    declared = int(obs.shape[0])
    if obs.chunks is None:
        stored = obs.id.get_storage_size() // max(1, obs.dtype.itemsize * int(np.prod(obs.shape[1:])))
    else:
        per_chunk = int(obs.chunks[0])
        stored = obs.id.get_num_chunks() * per_chunk if all(c == s for c, s in zip(obs.chunks[1:], obs.shape[1:])) \
            else declared  # frames split across chunks (not a layout tarp writes): counting chunks says nothing
    if stored < declared:
        return f"{name}/observations declares {declared} frames but stores {stored} (its data was never written)"
    return None


def _group_shapes(group: h5py.Group) -> dict:
    shapes = {}

    def visit(key, obj):
        if isinstance(obj, h5py.Dataset):
            shapes[key] = (tuple(obj.shape), obj.dtype)

    group.visititems(visit)
    return shapes


def _episode_arrays(ep: Episode) -> dict:
    arrays = {"observations": ep.observations, "actions": ep.actions, "rewards": ep.rewards,
              "terminations": ep.terminations, "truncations": ep.truncations,
              "infos/state": ep.states, "infos/background_id": ep.background_ids,
              "infos/success": ep.successes}
    return {k: v for k, v in arrays.items() if v is not None}


def _episode_shapes(ep: Episode) -> dict:
    return {k: (tuple(np.shape(v)), np.asarray(v).dtype) for k, v in _episode_arrays(ep).items()}


# ---------------------------------------------------------------------------------------------
# reader

FINITE_KEYS = ("actions", "rewards", "infos/state")  # the float arrays whose values must be finite


def nonfinite_values(path, index: int, arrays: dict) -> Optional[str]:
    """The one-line problem of episode `index` when one of its `arrays` ({key: array}) holds NaN or inf."""
    for key, values in arrays.items():
        values = None if values is None else np.asarray(values)
        if values is not None and values.dtype.kind == "f" and not np.isfinite(values).all():
            return f"{path}: {episode_name(index)}/{key} holds NaN or infinite values"
    return None


class Dataset:
    """An open, validated dataset file. Use `open_dataset(path)`; a context manager."""

    def __init__(self, path: Path, file: h5py.File, attrs: dict, lengths: List[int]):
        self.path = path
        self._file = file
        self.attrs = attrs
        self.episode_lengths = lengths  # T of each episode

    @property
    def num_episodes(self) -> int:
        return len(self.episode_lengths)

    @property
    def num_steps(self) -> int:
        return int(sum(self.episode_lengths))

    @property
    def has_rewards(self) -> bool:
        return self.attrs["supervision"] == "rewards"

    @property
    def image_shape(self):
        return tuple(self.attrs["image_shape"])

    @property
    def state_dim(self) -> int:
        return int(self._file[episode_name(0)]["infos/state"].shape[1])

    def episode(self, index: int) -> Episode:
        if not 0 <= index < self.num_episodes:
            raise IndexError(f"{self.path}: episode {index} out of range (0..{self.num_episodes - 1})")
        g = self._file[episode_name(index)]
        seed = g.attrs.get("seed")
        return Episode(
            observations=g["observations"][()],
            actions=g["actions"][()],
            rewards=g["rewards"][()] if "rewards" in g else None,
            terminations=g["terminations"][()],
            truncations=g["truncations"][()],
            states=g["infos/state"][()],
            background_ids=g["infos/background_id"][()],
            seed=None if seed is None else int(seed),
            successes=g["infos/success"][()].astype(np.float32) if "infos/success" in g else None,
        )

    def frames(self, index: int, rows: np.ndarray) -> np.ndarray:
        """Frames `rows` (increasing indices) of episode `index`, (len(rows), H, W, C) uint8. The span from the
        first to the last is read in one slice: h5py's point selection of scattered rows measured 12x slower
        than decompressing the whole span (41.6 s against 4.2 s for 10,000 stacks of 90 episodes of 501 frames)."""
        rows = np.asarray(rows, np.int64)
        if not len(rows):
            return self._file[episode_name(index)]["observations"][0:0]
        span = self._file[episode_name(index)]["observations"][int(rows[0]):int(rows[-1]) + 1]
        return span[rows - rows[0]]

    def value_problem(self) -> Optional[str]:
        """The first episode whose actions, rewards or states hold a NaN or an infinity (which pretraining would
        meet as a loss that diverged at step 1), as one line; None when every value is finite. Reads those
        arrays, not the frames."""
        for i in range(self.num_episodes):
            group = self._file[episode_name(i)]
            problem = nonfinite_values(self.path, i, {k: group[k][()] for k in FINITE_KEYS if k in group})
            if problem:
                return problem
        return None

    def episode_returns(self) -> Optional[List[float]]:
        """Each episode's summed reward (reads only the rewards), or None without rewards."""
        if not self.has_rewards:
            return None
        return [float(np.sum(self._file[episode_name(i)]["rewards"][()], dtype=np.float64))
                for i in range(self.num_episodes)]

    @property
    def has_success(self) -> bool:
        """Whether the episodes carry the env's success flags (infos/success)."""
        return self.num_episodes > 0 and "infos/success" in self._file[episode_name(0)]

    def episode_successes(self) -> Optional[List[bool]]:
        """Whether each episode succeeded (any frame's flag set; reads only the flags), or None
        when the file has no success data."""
        if not self.has_success:
            return None
        return [bool(np.any(self._file[episode_name(i)]["infos/success"][()])) for i in range(self.num_episodes)]

    def episodes(self) -> Iterator[Episode]:
        for i in range(self.num_episodes):
            yield self.episode(i)

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __repr__(self):
        a = self.attrs
        return (f"Dataset({str(self.path)!r}, {a['suite']}/{a['task']}, policy={a['policy']}, "
                f"episodes={self.num_episodes}, steps={self.num_steps})")


def _open_h5(path: Path, mode: str) -> h5py.File:
    if not path.exists():
        hint = ""
        if Path(str(path) + PARTIAL_SUFFIX).exists():
            hint = f" (an interrupted collection left {path}{PARTIAL_SUFFIX}; finish it with tarp collect --resume)"
        raise BadInput(f"no such dataset file: {path}{hint}")
    if path.is_dir():
        raise BadInput(f"{path}: is a directory, not a dataset file")
    if not h5py.is_hdf5(path):
        raise BadInput(f"{path}: not an HDF5 file")
    try:
        return h5py.File(path, mode)
    except OSError as err:
        raise BadInput(f"{path}: unreadable HDF5 file ({err})") from None


def _validate_file(path: Path, f: h5py.File, partial: bool = False):
    """Check the layout; return (attrs, episode lengths). Raise BadInput naming the first problem.

    With `partial`, the counts may lag the groups (a trailing unfinished episode is allowed).
    """
    raw = f.attrs
    for key in REQUIRED_ATTRS:
        if key not in raw:
            raise BadInput(f"{path}: missing file attribute {key!r}")
    try:
        attrs = _decode_attrs(raw)
    except (ValueError, TypeError) as err:
        raise BadInput(f"{path}: unreadable file attribute ({err})") from None
    if attrs["format_version"] > FORMAT_VERSION:
        raise BadInput(f"{path}: format version {attrs['format_version']} is newer than this tarp reads "
                       f"({FORMAT_VERSION}); upgrade tarp")
    try:
        _check_user_attrs(attrs)
    except (ValueError, TypeError, AttributeError) as err:
        raise BadInput(f"{path}: bad file attribute: {err}") from None

    indices = []
    for key in f.keys():
        m = _EPISODE_NAME.match(key)
        if not m or not isinstance(f[key], h5py.Group):
            raise BadInput(f"{path}: unexpected object {key!r} (expected groups episode_00000, episode_00001, ...)")
        indices.append(int(m.group(1)))
    indices.sort()
    if indices != list(range(len(indices))):
        missing = sorted(set(range(max(indices) + 1)) - set(indices))
        raise BadInput(f"{path}: {episode_name(missing[0])} is missing (episodes must be numbered from 0 without gaps)")
    total = int(attrs["total_episodes"])
    if partial:
        indices = indices[:total]
    if len(indices) != total:
        raise BadInput(f"{path}: file attribute total_episodes is {total} but the file holds {len(indices)} episodes")
    if total == 0 and not partial:
        raise BadInput(f"{path}: holds no episodes")

    lengths, state_dim, has_success = [], None, None
    for i in indices:
        name = episode_name(i)
        shapes = _group_shapes(f[name])
        problem = _episode_problem(name, shapes, attrs, state_dim, has_success) or _unstored_frames(name, f[name])
        if problem:
            raise BadInput(f"{path}: {problem}")
        state_dim = shapes["infos/state"][0][1]
        has_success = "infos/success" in shapes
        lengths.append(shapes["observations"][0][0] - 1)
    if sum(lengths) != int(attrs["total_steps"]) and not partial:  # a resumed writer rewrites the count
        raise BadInput(f"{path}: file attribute total_steps is {attrs['total_steps']} but the episodes hold "
                       f"{sum(lengths)} steps")
    return attrs, lengths


def open_dataset(path) -> Dataset:
    """Open and validate a dataset file; BadInput says precisely what is wrong with a bad one."""
    path = Path(path)
    f = _open_h5(path, "r")
    try:
        attrs, lengths = _validate_file(path, f)
    except BaseException:
        f.close()
        raise
    return Dataset(path, f, attrs, lengths)


def validate_dataset(path) -> dict:
    """Validate a file and return its attributes (the file is closed again)."""
    with open_dataset(path) as ds:
        return dict(ds.attrs)


def dataset_checksum(path) -> str:
    """sha256 of the file's bytes, as hex."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


# ---------------------------------------------------------------------------------------------
# writer

def _resumable_lengths(partial: Path, f: h5py.File, attrs: dict) -> List[int]:
    """The finished episodes' lengths of a partial file whose attributes match `attrs`."""
    old, lengths = _validate_file(partial, f, partial=True)
    for key in attrs:  # every attribute the caller gives must match the file's
        mine = _decode_attrs(_encode_attrs({key: attrs[key]}))[key]
        if old.get(key) != mine:
            raise BadInput(f"{partial}: cannot resume: it was collected with {key}={old.get(key)!r}, "
                           f"not {mine!r} (use --force to start over)")
    return lengths


class DatasetWriter:
    """Writes `path + ".partial"` episode by episode and renames it to `path` on `close()`.

    `attrs` must hold USER_ATTRS (suite, task, policy, seed, image_shape (H, W, C), action_space dict,
    distractors, supervision) and may hold more (any JSON-able values). With `resume`, an existing
    partial file is reopened: its attributes must match `attrs`, its finished episodes are kept and an
    unfinished trailing group is dropped. Without `resume`, an existing partial file is replaced.
    """

    def __init__(self, path, attrs: dict, resume: bool = False):
        from tarp_core import __version__

        _check_user_attrs(attrs)
        self.path = Path(path)
        self.partial_path = Path(str(self.path) + PARTIAL_SUFFIX)
        self.attrs = dict(attrs)
        self.attrs["image_shape"] = tuple(int(v) for v in attrs["image_shape"])
        self.attrs["action_space"] = dict(attrs["action_space"])
        self._state_dim: Optional[int] = None
        self._has_success: Optional[bool] = None
        self.path.parent.mkdir(parents=True, exist_ok=True)

        if resume and self.partial_path.exists():
            self._file = self._reopen()
        else:
            self._file = h5py.File(self.partial_path, "w")
            full = dict(self.attrs, format_version=FORMAT_VERSION, tarp_version=__version__,
                        total_episodes=0, total_steps=0)
            for key, value in _encode_attrs(full).items():
                self._file.attrs[key] = value
            self.num_episodes, self.num_steps = 0, 0
            self._file.flush()

    @staticmethod
    def check_resumable(path, attrs: dict) -> int:
        """How many finished episodes `path + ".partial"` holds; BadInput if it cannot be resumed with `attrs`."""
        partial = Path(str(path) + PARTIAL_SUFFIX)
        with _open_h5(partial, "r") as f:
            return len(_resumable_lengths(partial, f, attrs))

    def _reopen(self) -> h5py.File:
        f = _open_h5(self.partial_path, "r+")
        try:
            lengths = _resumable_lengths(self.partial_path, f, self.attrs)
            for key in list(f.keys()):  # an episode that was being written when the collection stopped
                if int(_EPISODE_NAME.match(key).group(1)) >= len(lengths):
                    del f[key]
            f.attrs["total_steps"] = int(sum(lengths))
            f.flush()
        except BaseException:
            f.close()
            raise
        self.num_episodes, self.num_steps = len(lengths), int(sum(lengths))
        if lengths:
            self._state_dim = int(f[episode_name(0)]["infos/state"].shape[1])
            self._has_success = "infos/success" in f[episode_name(0)]
        return f

    def check_episode(self, ep: Episode) -> None:
        """Raise ValueError if the episode does not fit this file's layout."""
        problem = _episode_problem("episode", _episode_shapes(ep), self.attrs, self._state_dim, self._has_success)
        if problem:
            raise ValueError(problem)

    def add_episode(self, ep: Episode) -> int:
        """Validate, write and flush one episode; return its index."""
        if self._file is None:
            raise ValueError(f"{self.partial_path}: writer is closed")
        self.check_episode(ep)
        # Room for the episode first: HDF5 dies on a write that runs out of space (tarp_core/diskspace.py).
        ensure_space(self.partial_path, int(sum(np.asarray(a).nbytes for a in _episode_arrays(ep).values()) * 1.1))
        index = self.num_episodes
        g = self._file.create_group(episode_name(index))
        h, w, c = self.attrs["image_shape"]
        g.create_dataset("observations", data=ep.observations, chunks=(1, h, w, c), **FRAME_COMPRESSION)
        g.create_dataset("actions", data=ep.actions)
        if ep.rewards is not None:
            g.create_dataset("rewards", data=ep.rewards)
        g.create_dataset("terminations", data=ep.terminations)
        g.create_dataset("truncations", data=ep.truncations)
        g.create_dataset("infos/state", data=ep.states)
        g.create_dataset("infos/background_id", data=ep.background_ids)
        if ep.successes is not None:
            g.create_dataset("infos/success", data=ep.successes)
        g.attrs["id"] = index
        g.attrs["total_steps"] = ep.num_steps
        if ep.seed is not None:
            g.attrs["seed"] = int(ep.seed)
        # The counts are written after the group: a group beyond total_episodes is unfinished.
        self._file.flush()
        self.num_episodes += 1
        self.num_steps += ep.num_steps
        self._file.attrs["total_episodes"] = self.num_episodes
        self._file.attrs["total_steps"] = self.num_steps
        self._file.flush()
        self._state_dim = int(ep.states.shape[1])
        self._has_success = ep.successes is not None
        return index

    def close(self) -> Path:
        """Finish the file and rename it to its final name; return that path."""
        if self._file is None:
            return self.path
        if self.num_episodes == 0:
            self.abort()
            raise ValueError(f"{self.partial_path}: no episodes written; the partial file was kept")
        self._file.flush()
        self._file.close()
        self._file = None
        with open(self.partial_path, "rb+") as fh:  # make the bytes durable before the rename
            os.fsync(fh.fileno())
        os.replace(self.partial_path, self.path)
        return self.path

    def abort(self) -> None:
        """Close without finalising: the partial file keeps the finished episodes for a resume."""
        if self._file is not None:
            self._file.flush()
            self._file.close()
            self._file = None

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self.abort()
