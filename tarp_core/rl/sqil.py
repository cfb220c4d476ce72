"""Soft Q imitation learning (SQIL, Reddy et al. 2019) on the downstream SAC of tarp_core.rl.offpolicy.

SQIL is SAC with one change: rewards. Demonstration transitions get reward 1, the agent's own
transitions reward 0, and every update batch is half demonstrations, half agent replay
(`sqil.demo_fraction`). The env's reward is never learned from; it is only measured, as
eval/return, like every transfer, so `tarp report --plot transfer` draws SQIL curves too.

The demonstrations are one HDF5 dataset of the target task, collected with
`tarp collect --tasks <task> --policy expert --supervision demonstrations` (rewards, if the
file has them, are ignored). They are held in the agent's representation: the oracle state,
features of the frozen encoder (each demo frame stack encoded once, in batches), or, when the
encoder is trained (scratch, --finetune), uint8 frame stacks built per batch as the agent's
own replay does.
"""

import os
from typing import Dict, Sequence, Union

import numpy as np
import torch

from tarp_core.config import SQILArgs
from tarp_core.errors import BadInput
from tarp_core.rl.replay import FeatureReplay

ENCODE_BATCH = 256  # frame stacks per encoder call when demos are encoded


def collect_hint(suite: str, task: str) -> str:
    return f"tarp collect --env {suite} --tasks {task} --policy expert --supervision demonstrations"


class _FrameDemos:
    """Demo transitions as uint8 frame stacks, gathered by index at each batch (trained encoders)."""

    def __init__(self, data, actions: np.ndarray, not_done: np.ndarray):
        self.data = data
        self.frame = data.step_arrays["frame"].numpy()
        self.first = data.step_arrays["first"].numpy()
        self.action, self.not_done = actions, not_done

    @property
    def size(self) -> int:
        return len(self.frame)

    def sample(self, batch_size: int, rng: np.random.Generator):
        idx = rng.integers(0, self.size, batch_size)
        frame, first = torch.from_numpy(self.frame[idx]), torch.from_numpy(self.first[idx])
        t = lambda a: torch.from_numpy(np.ascontiguousarray(a)).unsqueeze(0)  # noqa: E731
        return (self.data.stack(frame, first).unsqueeze(0), t(self.action[idx]), torch.ones(1, batch_size),
                t(self.not_done[idx]), self.data.stack(frame + 1, first).unsqueeze(0))


@torch.no_grad()
def encode_frames(data, encoder, batch: int = ENCODE_BATCH) -> np.ndarray:
    """Features (N, D) of every frame's stack; stacks are built (uint8) one batch at a time."""
    starts, ends = data.episode_frames[:, 0], data.episode_frames[:, 1]
    first = torch.from_numpy(np.repeat(starts, ends - starts + 1))
    out = np.empty((len(first), encoder.latent), np.float32)
    for i in range(0, len(first), batch):
        frames = torch.arange(i, min(i + batch, len(first)))
        out[i:i + len(frames)] = encoder(data.stack(frames, first[frames])).numpy()
    return out


class SQILDemos:
    """The demonstrations of one SQIL run: what the run records and how it forms batches.

    `demos` is a dataset file (or a sequence of them) of the target task; `config` the run's
    config ("sqil.demo_fraction"). The run layer (tarp_core.runs.transfer.learners) calls prepare (before
    the run: read and check the files), registers the files in its store and records
    `recorded_config(their dataset ids)`; tarp_core.rl.offpolicy.SACTransfer calls attach (the demo buffer
    in the agent's representation) and sample. Nothing here sees a store.
    """

    def __init__(self, demos: Union[str, os.PathLike, Sequence], config: Dict):  # config: sqil_config(...)
        paths = [demos] if isinstance(demos, (str, os.PathLike)) else list(demos)
        self.paths = [os.path.abspath(str(p)) for p in paths]
        if not self.paths:
            raise BadInput("SQIL needs a demonstration dataset")
        self.fraction = SQILArgs.of(config).demo_fraction  # declared there: its default and its range (0, 1)
        self.data, self.buffer, self.size = None, None, None  # size: (episodes, steps), read by prepare

    def prepare(self, suite: str, task: str, env_options: Dict, *, channels: int) -> None:
        """Read the files, refusing another suite or task, discrete actions, or frames unlike the env's
        (`env_options`, Representation.env_options, and the suite's `channels`)."""
        from tarp_core.data.offline import OfflineData

        for path in self.paths:
            if not os.path.isfile(path):
                raise BadInput(f"demonstration file not found: {path}")
        size = int(env_options["image_size"])
        data = OfflineData.load(self.paths, frame_stack=int(env_options["frame_stack"]))
        info = data.info
        for path, file_task in zip(self.paths, info.file_tasks):
            if info.suite != suite or file_task != task:
                raise BadInput(f"{path} holds {info.suite} task {file_task}, but SQIL's target is {suite} task "
                               f"{task}; collect demonstrations with `{collect_hint(suite, task)}`")
        if info.discrete:
            raise BadInput(f"{self.paths[0]} has discrete actions; SQIL here builds on SAC (continuous actions)")
        if (info.image_size, info.channels) != (size, channels):
            raise BadInput(f"{self.paths[0]} has {info.image_size}x{info.image_size}x{info.channels} frames, "
                           f"the {suite} env {size}x{size}x{channels}")
        self.data, self.size = data, (int(info.episodes), int(info.steps))

    def recorded_config(self, dataset_ids: Sequence[int]) -> Dict:
        """What a SQIL run records beside its SAC config: the files, their store ids, their size."""
        if self.size is None:
            raise RuntimeError("SQILDemos.prepare reads the demonstrations first")
        one = len(self.paths) == 1
        return {"algo": "sqil", "sqil.demo_fraction": self.fraction,
                "demos": self.paths[0] if one else self.paths,
                "demo_dataset": int(dataset_ids[0]) if one else [int(i) for i in dataset_ids],
                "demo_episodes": self.size[0], "demo_steps": self.size[1]}

    def attach(self, agent) -> None:
        """Fill the demo buffer in `agent`'s representation (a transfer._Agent)."""
        data, kind = self.data, agent.rep.kind
        steps = data.step_arrays
        if data.info.action_dim != agent.low.shape[0]:
            raise BadInput(f"the demonstrations have {data.info.action_dim}-d actions, the env "
                           f"{agent.low.shape[0]}-d")
        actions = np.clip(agent.normalise(steps["action"].numpy()), -1.0, 1.0).astype(np.float32)
        not_done = 1.0 - steps["terminal"].numpy().astype(np.float32)
        if kind == "trained":
            self.buffer = _FrameDemos(data, actions, not_done)
            return
        if kind == "oracle":
            rows = agent.rep.state(data.states)
            if rows.shape[1] != agent.state_dim:
                raise BadInput(f"the demonstrations' states are {rows.shape[1]}-d, the env's {agent.state_dim}-d")
        else:  # frozen: every frame stack encoded once; the frames are not kept
            rows = encode_frames(data, agent.rep.encoder)
        frame = steps["frame"].numpy()
        n = len(frame)
        self.buffer = FeatureReplay(n, 1, rows.shape[1], actions.shape[1])
        self.buffer.load_state_dict({"obs": rows[frame][:, None], "next_obs": rows[frame + 1][:, None],
                                     "action": actions[:, None], "reward": np.ones((n, 1), np.float32),
                                     "not_done": not_done[:, None], "size": n, "next": 0})
        self.data = None  # features only from here on: free the frames

    def sample(self, replay, batch_size: int, rng: np.random.Generator):
        """(obs, action, reward, not_done, next_obs), member axis 1: demos with reward 1, then agent
        steps with reward 0 (the env reward in `replay` is not used)."""
        demo_n = min(max(int(round(batch_size * self.fraction)), 1), batch_size - 1)
        demo = self.buffer.sample(demo_n, rng)
        own = list(replay.sample(batch_size - demo_n, rng))
        own[2] = torch.zeros_like(own[2])
        return tuple(torch.cat([d, o], dim=1) for d, o in zip(demo, own))
