"""Offline multi-task datasets in memory, and the batch sampler of every pretraining objective.

All frames of all files live in ONE uint8 array `(N, C, H, W)` (transposed once at
load); episodes are contiguous ranges of it. A batch builds its frame stacks by
index (oldest frame first; the first frames of an episode repeat the episode's
first frame, as the env does at reset), so memory holds one copy of each frame and
a batch copies only the frames it uses. Batches stay uint8; networks convert.

Per step t of an episode (0 <= t < T) the sampler can give:
  obs (B, stack*C, H, W) uint8 of observation t, action (B, A) float32 or (B,)
  int64, task (B,) int64, reward (B,) and return (B,) (discounted return-to-go,
  with `gamma`), positive_obs (observation t+k, clipped to the episode's last
  observation T), next_obs / terminal, and sequences for horizon h > 1:
  obs_seq (B, h+1, ...) observations t..t+h, actions_seq (B, h, A) actions t..t+h-1,
  reward_seq (B, h), mask_seq (B, h) 1 where step t+i exists (sequences are clipped
  at the episode end and masked there).
By default (`draw="task"`) each sample first draws a task uniformly, then a step uniformly among
that task's steps, so every task weighs the same in a batch whatever its share of the data (the
paper's losses sum over tasks); `draw="step"` draws uniformly over all steps of all files, so a
task weighs its share of the steps (the pretraining hyperparameter `sampling`).
"""

import os
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch

from tarp_core.errors import BadInput, unknown

SAMPLING = ("task", "step")  # how a batch draws its steps (pretraining hyperparameter "sampling")


@dataclass
class DataInfo:
    """What an objective needs to know about the data it trains on."""

    files: Tuple[str, ...]
    file_tasks: Tuple[str, ...]          # task name of each file
    tasks: Tuple[str, ...]               # task id -> task name (sorted names)
    suite: str
    supervision: Tuple[str, ...]         # per file: "rewards" or "demonstrations"
    file_has_rewards: Tuple[bool, ...]
    image_size: int
    channels: int
    frame_stack: int
    discrete: bool
    action_dim: int                      # continuous: A; discrete: 1
    num_actions: Optional[int]           # discrete only
    episodes: int
    steps: int
    action_mean: np.ndarray = field(repr=False, default=None)    # (tasks, A) per-task mean action (continuous)
    action_counts: np.ndarray = field(repr=False, default=None)  # (tasks, n) per-task action counts (discrete)

    @property
    def has_rewards(self) -> bool:
        """True when every file carries rewards."""
        return all(self.file_has_rewards)

    @property
    def num_tasks(self) -> int:
        return len(self.tasks)

    def as_dict(self) -> Dict:
        return {"files": list(self.files), "file_tasks": list(self.file_tasks), "tasks": list(self.tasks),
                "suite": self.suite, "supervision": list(self.supervision), "image_size": self.image_size,
                "channels": self.channels, "frame_stack": self.frame_stack, "discrete": self.discrete,
                "action_dim": self.action_dim, "num_actions": self.num_actions,
                "episodes": self.episodes, "steps": self.steps}


def find_datasets(paths: Sequence[str]) -> List[str]:
    """Expand folders into their `*.h5` files (sorted); a missing path is a BadInput."""
    files: List[str] = []
    for path in map(str, paths):
        if os.path.isdir(path):
            found = sorted(os.path.join(path, n) for n in os.listdir(path) if n.endswith((".h5", ".hdf5")))
            if not found:
                holding = sorted(os.path.join(path, n) for n in os.listdir(path)
                                 if os.path.isdir(os.path.join(path, n))
                                 and any(f.endswith((".h5", ".hdf5")) for f in os.listdir(os.path.join(path, n))))
                hint = f" (its subfolders hold some: name one of {', '.join(holding)})" if holding else ""
                raise BadInput(f"no dataset files (*.h5) in folder {path}{hint}")
            files += found
        elif os.path.exists(path):
            files.append(path)
        else:
            raise BadInput(f"dataset file not found: {path}")
    return files


def _action_kind(space: Dict) -> Tuple[bool, int, Optional[int]]:
    """(discrete, action_dim, num_actions) of a file's action-space attribute."""
    if space.get("type") == "discrete":
        return True, 1, int(space["n"])
    return False, int(np.prod(space["shape"])), None


class OfflineData:
    """Frames, actions and rewards of one or more dataset files, and a uniform step sampler."""

    def __init__(self, info: DataInfo, frames: np.ndarray, steps: Dict[str, np.ndarray],
                 episode_frames: np.ndarray, states: np.ndarray, background_ids: np.ndarray):
        self.info = info
        self.frames = torch.from_numpy(frames)            # (N, C, H, W) uint8, shared with numpy
        self.episode_frames = episode_frames              # (E, 2) [first, last] global frame index
        self.states = states                              # (N, S) float32, per frame
        self.background_ids = background_ids              # (N,) int32, per frame
        self.step_arrays = {k: torch.from_numpy(v) for k, v in steps.items()}  # per step, episode order
        self.frame_stack = info.frame_stack
        self._stack_offsets = torch.arange(-(info.frame_stack - 1), 1)
        # Steps grouped by task (each task's steps in file order) for the task-first draw.
        task = self.step_arrays["task"]
        self._task_steps = torch.argsort(task, stable=True)
        counts = torch.bincount(task, minlength=info.num_tasks)
        self._task_present = torch.nonzero(counts).flatten()   # tasks with at least one step
        self._task_count = counts
        self._task_start = torch.cumsum(counts, 0) - counts

    # ---- loading ----------------------------------------------------------------------------

    @classmethod
    def load(cls, paths: Sequence[str], frame_stack: int = 3, gamma: Optional[float] = None,
             progress=None) -> "OfflineData":
        """Read dataset files (through the one dataset reader) into memory.

        `progress(phase, done, total)` is called once per file read, if given.
        """
        from tarp_core.data.hdf5 import open_dataset

        files = find_datasets(paths)
        if not files:
            raise BadInput("no dataset files given")
        opened = []
        try:
            for path in files:
                opened.append(open_dataset(path))
            return cls._from_datasets(files, opened, frame_stack, gamma, progress)
        finally:
            for ds in opened:
                ds.close()

    @classmethod
    def _from_datasets(cls, files, datasets, frame_stack, gamma, progress):
        from tarp_core.data.hdf5 import nonfinite_values

        tasks = tuple(sorted({str(ds.attrs["task"]) for ds in datasets}))
        task_id = {t: i for i, t in enumerate(tasks)}
        shape = tuple(int(x) for x in datasets[0].attrs["image_shape"])
        suites = {str(ds.attrs.get("suite", "")) for ds in datasets}
        if len(suites) > 1:
            raise BadInput(f"datasets come from several suites ({', '.join(sorted(suites))}); use one suite")
        space = dict(datasets[0].attrs["action_space"])
        discrete, action_dim, num_actions = _action_kind(space)
        for path, ds in zip(files, datasets):
            if tuple(int(x) for x in ds.attrs["image_shape"]) != shape:
                raise BadInput(f"{path} has images of shape {tuple(ds.attrs['image_shape'])}, "
                               f"but {files[0]} has {shape}; pretrain on datasets of one image size")
            if _action_kind(dict(ds.attrs["action_space"])) != (discrete, action_dim, num_actions):
                raise BadInput(f"{path} has action space {ds.attrs['action_space']}, but {files[0]} has "
                               f"{space}; pretrain on datasets of one action space")
        height, width, channels = shape

        # The reader knows every episode's length, so one array is allocated up front and each
        # episode is copied (transposed) into it as it is read: memory holds one copy of the frames.
        lengths = [list(ds.episode_lengths) for ds in datasets]
        num_steps = sum(sum(ls) for ls in lengths)
        num_frames = num_steps + sum(len(ls) for ls in lengths)
        num_episodes = sum(len(ls) for ls in lengths)
        if num_steps == 0:
            raise BadInput(f"the datasets hold no steps: {', '.join(files)}")
        _check_memory(num_frames * channels * height * width, files)
        frames = np.empty((num_frames, channels, height, width), dtype=np.uint8)
        states = np.empty((num_frames, datasets[0].state_dim), np.float32)
        background = np.empty(num_frames, np.int32)
        file_has_rewards = tuple(bool(ds.has_rewards) for ds in datasets)
        any_rewards = any(file_has_rewards)
        step_frame = np.empty(num_steps, np.int64)
        step_first = np.empty(num_steps, np.int64)
        step_last = np.empty(num_steps, np.int64)
        step_task = np.empty(num_steps, np.int64)
        step_terminal = np.zeros(num_steps, np.bool_)
        actions = np.empty((num_steps,) if discrete else (num_steps, action_dim),
                           np.int64 if discrete else np.float32)
        rewards = np.zeros(num_steps, np.float32) if any_rewards else None
        returns = np.zeros(num_steps, np.float32) if any_rewards and gamma is not None else None
        reward_mask = np.zeros(num_steps, np.bool_) if any_rewards else None
        episode_frames = np.empty((num_episodes, 2), np.int64)

        fr = st = e = 0
        for f, (path, ds) in enumerate(zip(files, datasets)):
            if ds.state_dim != states.shape[1]:
                raise BadInput(f"{path} has states of size {ds.state_dim}, but {files[0]} has {states.shape[1]}")
            task = task_id[str(ds.attrs["task"])]
            for i in range(ds.num_episodes):
                ep = ds.episode(i)
                problem = nonfinite_values(path, i, {"actions": ep.actions, "rewards": ep.rewards,
                                                     "infos/state": ep.states})
                if problem:  # checked on the arrays as read, before they are copied in
                    raise BadInput(problem)
                n, t = len(ep.observations), len(ep.actions)
                frames[fr:fr + n] = ep.observations.transpose(0, 3, 1, 2)
                states[fr:fr + n] = ep.states
                background[fr:fr + n] = ep.background_ids
                episode_frames[e] = (fr, fr + n - 1)
                step_frame[st:st + t] = np.arange(fr, fr + t)
                step_first[st:st + t] = fr
                step_last[st:st + t] = fr + n - 1
                step_task[st:st + t] = task
                step_terminal[st:st + t] = ep.terminations
                actions[st:st + t] = ep.actions.reshape(actions[st:st + t].shape)
                if ep.rewards is not None:
                    rewards[st:st + t] = ep.rewards
                    reward_mask[st:st + t] = True
                    if returns is not None:
                        returns[st:st + t] = discounted_returns(ep.rewards, gamma)
                fr, st, e = fr + n, st + t, e + 1
            if progress is not None:
                progress("load datasets", f + 1, len(files))

        action_mean = action_counts = None
        if discrete:
            action_counts = np.zeros((len(tasks), num_actions), np.int64)
            np.add.at(action_counts, (step_task, actions), 1)
        else:
            action_mean = np.zeros((len(tasks), action_dim), np.float32)
            for i in range(len(tasks)):
                rows = step_task == i
                if rows.any():
                    action_mean[i] = actions[rows].mean(0)

        steps = {"frame": step_frame, "first": step_first, "last": step_last, "task": step_task,
                 "terminal": step_terminal, "action": actions}
        if rewards is not None:
            steps["reward"] = rewards
            steps["reward_mask"] = reward_mask
        if returns is not None:
            steps["return"] = returns
        info = DataInfo(
            files=tuple(files), file_tasks=tuple(str(ds.attrs["task"]) for ds in datasets), tasks=tasks,
            suite=suites.pop(), supervision=tuple(str(ds.attrs["supervision"]) for ds in datasets),
            file_has_rewards=file_has_rewards, image_size=height, channels=channels, frame_stack=frame_stack,
            discrete=discrete, action_dim=action_dim, num_actions=num_actions,
            episodes=num_episodes, steps=num_steps, action_mean=action_mean, action_counts=action_counts)
        return cls(info, frames, steps, episode_frames, states, background)

    # ---- held-out episodes ------------------------------------------------------------------

    def holdout(self, share: float, seed: int) -> Tuple["OfflineData", "OfflineData"]:
        """(training, held-out): `share` of each task's episodes (at least one, drawn with `seed`) held out,
        the rest kept for training. Both share this data's frames (no copy); their `info` counts their own
        episodes and steps. BadInput when a task has too few episodes to keep one on each side."""
        first_of_step = self.step_arrays["first"].numpy()
        task_of_step = self.step_arrays["task"].numpy()
        starts = self.episode_frames[:, 0]
        # each episode's task: that of its first step (every episode has one; its steps start at its first frame)
        episode_task = task_of_step[np.searchsorted(first_of_step, starts)]
        rng = np.random.default_rng(int(seed))
        held = np.zeros(len(starts), np.bool_)
        for task in range(self.info.num_tasks):
            episodes = np.flatnonzero(episode_task == task)
            if len(episodes) == 0:
                continue
            n = max(1, int(round(share * len(episodes))))
            if n >= len(episodes):
                raise BadInput(f"validation={share} holds out {n} of task {self.info.tasks[task]}'s {len(episodes)} "
                               f"episodes and leaves none to train on; collect more episodes or lower validation")
            held[rng.choice(episodes, n, replace=False)] = True
        held_step = np.isin(first_of_step, starts[held])
        return self._subset(~held, ~held_step), self._subset(held, held_step)

    def _subset(self, episodes: np.ndarray, steps: np.ndarray) -> "OfflineData":
        import dataclasses

        arrays = {k: v.numpy()[steps] for k, v in self.step_arrays.items()}
        info = dataclasses.replace(self.info, episodes=int(episodes.sum()), steps=int(steps.sum()))
        return OfflineData(info, self.frames.numpy(), arrays, self.episode_frames[episodes], self.states,
                           self.background_ids)

    # ---- sampling ---------------------------------------------------------------------------

    @property
    def num_steps(self) -> int:
        return self.info.steps

    def stack(self, frame: torch.Tensor, first: torch.Tensor) -> torch.Tensor:
        """Frame stacks ending at global frame indices `frame` (never reaching before `first`)."""
        index = torch.maximum(frame.unsqueeze(-1) + self._stack_offsets, first.unsqueeze(-1))
        # index_select copies whole frames: 10x faster than advanced indexing on uint8 frames.
        stacked = torch.index_select(self.frames, 0, index.reshape(-1))
        return stacked.view(*index.shape[:-1], -1, *self.frames.shape[2:])

    def draw_steps(self, batch_size: int, generator: torch.Generator, draw: str = "task") -> torch.Tensor:
        """Step indices of a batch: a uniform task, then a uniform step of it ("task"), or uniform
        over all steps ("step")."""
        if draw == "step":
            return torch.randint(self.num_steps, (batch_size,), generator=generator)
        if draw != "task":
            raise unknown("sampling", draw, SAMPLING)
        tasks = self._task_present[torch.randint(len(self._task_present), (batch_size,), generator=generator)]
        within = (torch.rand(batch_size, generator=generator, dtype=torch.float64)
                  * self._task_count[tasks]).long().clamp_(max=self._task_count[tasks] - 1)
        return self._task_steps[self._task_start[tasks] + within]

    def sample(self, batch_size: int, generator: torch.Generator, horizon: int = 1,
               positive_offset: Optional[int] = None, next_obs: bool = False,
               draw: str = "task") -> Dict[str, torch.Tensor]:
        """A batch of `batch_size` steps, drawn as `draw` says (see the module docstring for the keys)."""
        s = self.step_arrays
        idx = self.draw_steps(batch_size, generator, draw)
        frame, first, last = s["frame"][idx], s["first"][idx], s["last"][idx]
        batch = {"obs": self.stack(frame, first), "action": s["action"][idx], "task": s["task"][idx]}
        if "reward" in s:
            batch["reward"] = s["reward"][idx]
            if not self.info.has_rewards:
                batch["reward_mask"] = s["reward_mask"][idx]
        if "return" in s:
            batch["return"] = s["return"][idx]
        if positive_offset is not None:
            batch["positive_obs"] = self.stack(torch.minimum(frame + positive_offset, last), first)
        if next_obs:
            batch["next_obs"] = self.stack(frame + 1, first)
            batch["terminal"] = s["terminal"][idx]
        if horizon > 1:
            remaining = (last - frame).unsqueeze(1)             # steps left in the episode, >= 1
            ahead = torch.arange(horizon)
            step_idx = idx.unsqueeze(1) + torch.minimum(ahead, remaining - 1)
            frame_seq = frame.unsqueeze(1) + torch.minimum(torch.arange(horizon + 1), remaining)
            batch["obs_seq"] = self.stack(frame_seq, first.unsqueeze(1).expand_as(frame_seq))
            batch["actions_seq"] = s["action"][step_idx]
            batch["mask_seq"] = (ahead < remaining).float()
            if "reward" in s:
                batch["reward_seq"] = s["reward"][step_idx]
        return batch


def _check_memory(frame_bytes: int, files) -> None:
    """BadInput before allocating when the frames alone would not fit in the memory available now."""
    try:
        with open("/proc/meminfo") as meminfo:
            available = next(int(line.split()[1]) * 1024 for line in meminfo if line.startswith("MemAvailable:"))
    except (OSError, StopIteration, ValueError):  # not Linux: no check
        return
    if frame_bytes > available:
        raise BadInput(f"the datasets' frames take {frame_bytes / 2 ** 30:.1f} GiB, more than the "
                       f"{available / 2 ** 30:.1f} GiB of memory available: {', '.join(map(str, files))}")


def discounted_returns(rewards: np.ndarray, gamma: float) -> np.ndarray:
    """Return-to-go G_t = r_t + gamma * G_{t+1} within one episode (G after the last step is 0)."""
    out = np.empty(len(rewards), np.float32)
    running = 0.0
    for t in range(len(rewards) - 1, -1, -1):
        running = float(rewards[t]) + gamma * running
        out[t] = running
    return out


def register_datasets(store, files: Sequence[str], collect_run_id=None) -> List[int]:
    """Store ids of dataset files, registering (with checksum) any the store does not know yet."""
    from tarp_core.data.hdf5 import dataset_checksum, open_dataset

    ids = []
    for path in files:
        record = store.get_dataset(str(path))
        if record is None:
            with open_dataset(path) as ds:
                a = ds.attrs
                ids.append(store.register_dataset(
                    path, a["suite"], a["task"], a["policy"], ds.num_episodes, ds.num_steps,
                    os.path.getsize(path), dataset_checksum(path), collect_run_id=collect_run_id,
                    supervision=a["supervision"]))
        else:
            ids.append(record.id)
    return ids


def suites_with_data(root) -> List[str]:
    """Names of the `<root>/<suite>/` folders that hold dataset files."""
    if not os.path.isdir(root):
        return []
    return sorted(name for name in os.listdir(root)
                  if os.path.isdir(os.path.join(root, name))
                  and any(n.endswith(".h5") for n in os.listdir(os.path.join(root, name))))


def default_suite(root, fallback: str = "dmc") -> str:
    """The one suite whose datasets are under `root`; `fallback` when there is none."""
    found = suites_with_data(root)
    if len(found) > 1:
        raise BadInput(f"datasets of several suites found in {root}/ ({', '.join(found)}); choose one with --env")
    return found[0] if found else fallback


def dataset_attrs(paths: Sequence[str]) -> Dict[str, dict]:
    """{path: attributes} of each file, validated (each file opened once; files are judged by their
    attributes, never by name). Read them once and hand them to recorded_frame_stack and
    refuse_target_data."""
    from tarp_core.data.hdf5 import validate_dataset

    return {str(path): validate_dataset(path) for path in paths}


def recorded_frame_stack(attrs: Dict[str, dict], default: int) -> int:
    """The frame stack the files were collected with (their `frame_stack` attribute, e.g. from `tarp
    collect --set env.frame_stack=K`; `default`, the suite's, for a file that does not record one).
    `attrs` is dataset_attrs' {path: attributes}. BadInput when the files differ: an encoder sees one
    stack size."""
    stacks = {path: int(a.get("frame_stack", default)) for path, a in attrs.items()}
    if len(set(stacks.values())) > 1:
        listed = ", ".join(f"{path} ({k})" for path, k in stacks.items())
        raise BadInput(f"the datasets were collected with different frame stacks: {listed}; pretrain on files "
                       "of one frame stack")
    return next(iter(stacks.values()), default)


def default_datasets(suite, root) -> List[str]:
    """Each pretrain task's expert-policy files in `<root>/<suite>/`, else every file of that task.

    Files are matched on their `suite`, `task` and `policy` attributes, never on their names
    (Meta-World's task names are prefixes of one another: button-press, button-press-wall).
    `suite` is a Suite (tarp_core.envs.get_suite); a task without data is a BadInput that says
    how to collect it.
    """
    folder = os.path.join(root, suite.name)
    names = sorted(os.listdir(folder)) if os.path.isdir(folder) else []
    paths = [os.path.join(folder, n) for n in names if n.endswith((".h5", ".hdf5"))]
    by_task: Dict[str, List[Tuple[str, str]]] = {}
    for path, a in dataset_attrs(paths).items():
        if str(a.get("suite", "")) == suite.name:
            by_task.setdefault(str(a["task"]), []).append((path, str(a.get("policy", ""))))
    files, missing = [], []
    for task in suite.pretrain_tasks:
        found = by_task.get(task, [])
        chosen = [p for p, policy in found if policy == "expert"] or [p for p, _ in found]
        if not chosen:
            missing.append(task)
        files += chosen
    if missing:
        have = [t for t in suite.pretrain_tasks if t not in missing]
        have = f" (found data for {', '.join(have)})" if have else ""
        raise BadInput(f"no {suite.name} datasets for pretrain task{'s' if len(missing) > 1 else ''} "
                       f"{', '.join(missing)} in {folder}/{have}; run `tarp collect --env {suite.name} --tasks "
                       f"{','.join(suite.pretrain_tasks)}` first, or name the files with --data")
    return files


def refuse_target_data(suite, attrs: Dict[str, dict], allow: bool = False) -> None:
    """BadInput (one line) when a file holds data of one of the suite's target tasks, unless `allow`.

    The paper's comparison needs the target task outside the pretraining data; the task is read
    from each file's `task` attribute (`attrs` is dataset_attrs' {path: attributes}).
    """
    if allow:
        return
    targets = set(suite.target_tasks)
    for path, a in attrs.items():
        task = str(a["task"])
        if task in targets:
            raise BadInput(f"{path} holds data of {task}, a target task of {suite.name} "
                           f"(targets: {', '.join(suite.target_tasks)}); pretraining must not see the target "
                           f"task: leave it out of --data, or pass --allow-target-data if you mean it")
