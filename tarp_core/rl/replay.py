"""Replay buffers, held as torch tensors on the learner's device (CPU or GPU).

Features (or states) are stored as float32 rows; images as uint8 frame stacks, channels-last,
one per step, built from each new frame as it arrives (a frame crosses to the device once; a batch
is one row gather in the layout the encoder takes, see FrameReplay).
Indices are drawn on the host from the caller's numpy Generator, so a buffer's batches
depend only on its own contents and that generator. Buffers keep a leading member axis
in what they return: FeatureReplay may hold M lockstep members that share one index draw
(the expert trainer); FrameReplay holds one agent.
"""

from typing import Dict

import numpy as np
import torch

_FEATURE_KEYS = ("obs", "next_obs", "action", "reward", "not_done")


def _tensor(value, device, dtype=None) -> torch.Tensor:
    return torch.as_tensor(np.asarray(value) if not isinstance(value, torch.Tensor) else value,
                           dtype=dtype).to(device)


def cat_members(parts) -> torch.Tensor:
    """Member batches (1, B, ...) joined on the member axis. Image batches (1, B, C, H, W) keep the
    channels-last layout FrameReplay gives them (a plain cat would copy them back to NCHW, and the
    encoder would then pay the uint8 layout change the stored stacks avoid); one member is passed as is."""
    if len(parts) == 1:
        return parts[0]
    if parts[0].dim() == 5:
        return torch.cat([p.permute(0, 1, 3, 4, 2) for p in parts]).permute(0, 1, 4, 2, 3)
    return torch.cat(parts, dim=0)


class FeatureReplay:
    """Transitions of M lockstep members with vector observations: (N, M, D) tensors."""

    def __init__(self, capacity: int, members: int, obs_dim: int, action_dim: int, device="cpu"):
        self.capacity, self.members, self.device = capacity, members, torch.device(device)
        zeros = lambda *shape: torch.zeros(shape, dtype=torch.float32, device=self.device)  # noqa: E731
        self.obs, self.next_obs = zeros(capacity, members, obs_dim), zeros(capacity, members, obs_dim)
        self.action = zeros(capacity, members, action_dim)
        self.reward, self.not_done = zeros(capacity, members), zeros(capacity, members)
        self.size = 0
        self._next = 0

    def add(self, obs, action, reward, terminated, next_obs):
        """One step of every member: obs (M, D), action (M, A), reward (M,), terminated (M,)."""
        i, d = self._next, self.device
        self.obs[i] = _tensor(obs, d, torch.float32)
        self.action[i] = _tensor(action, d, torch.float32)
        self.reward[i] = _tensor(reward, d, torch.float32)
        self.not_done[i] = 1.0 - _tensor(terminated, d, torch.float32)
        self.next_obs[i] = _tensor(next_obs, d, torch.float32)
        self._next = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def state_dict(self) -> Dict:
        return {**{k: getattr(self, k)[:self.size].cpu().clone() for k in _FEATURE_KEYS},
                "size": self.size, "next": self._next}

    def load_state_dict(self, state: Dict) -> None:
        size = int(state["size"])
        if size > self.capacity:
            raise ValueError(f"a replay state of {size} transitions does not fit a buffer of {self.capacity}")
        for k in _FEATURE_KEYS:
            getattr(self, k)[:size] = _tensor(state[k], self.device, torch.float32)
        self.size, self._next = size, int(state["next"])

    def sample(self, batch_size: int, rng: np.random.Generator):
        """(obs, action, reward, not_done, next_obs) tensors shaped (M, B, ...)."""
        idx = torch.from_numpy(rng.integers(0, self.size, batch_size)).to(self.device)
        pick = lambda a: a.index_select(0, idx).transpose(0, 1).contiguous()  # noqa: E731
        return pick(self.obs), pick(self.action), pick(self.reward), pick(self.not_done), pick(self.next_obs)


class FrameReplay:
    """Image transitions of one agent. Slot i holds the stacked observation whose newest frame came
    after step i, its own episode's `frame_stack` newest frames (the episode's first frame repeats at
    its start, as the env's reset stacking does), stored channels-last: (capacity, H, W, stack*C).

    Stored whole, a sampled stack is already in the layout the encoder's convolutions take, so a batch
    is one row gather; building it from single frames meant a uint8 layout change of every batch, twice
    per update (about 3 ms each at batch 128: docs/results.md, "The heavy paths"). That costs
    `frame_stack` times the memory of single frames; checkpoints keep single frames (`state_dict`)."""

    def __init__(self, capacity: int, frame_shape, frame_stack: int, action_dim: int, device="cpu"):
        self.capacity, self.frame_stack, self.device = capacity, frame_stack, torch.device(device)
        self.frame_shape = tuple(frame_shape)
        c, h, w = self.frame_shape
        # Uninitialised: a slot is read only once written, and the pages of a large buffer are then
        # committed as it fills rather than all at the start.
        self.stacks = torch.empty((capacity, h, w, frame_stack * c), dtype=torch.uint8, device=self.device)
        # Host-side bookkeeping (indices are computed on the host): numpy arrays.
        self.episode_start = np.zeros(capacity, np.int64)  # absolute slot counter of the episode's first frame
        self.has_next = np.zeros(capacity, bool)  # slot i is the start of a stored transition i -> i+1
        self.action = torch.zeros((capacity, action_dim), dtype=torch.float32, device=self.device)
        self.reward = torch.zeros(capacity, dtype=torch.float32, device=self.device)
        self.not_done = torch.zeros(capacity, dtype=torch.float32, device=self.device)
        self._count = 0  # absolute number of frames written
        self._start = 0

    def _put_frame(self, frame) -> int:
        slot = self._count % self.capacity
        frame = _tensor(frame, self.device).permute(1, 2, 0)  # (H, W, C)
        c = self.frame_shape[0]
        if self._count == self._start:  # an episode's first frame fills its whole stack
            self.stacks[slot] = frame.repeat(1, 1, self.frame_stack)
        else:  # the previous stack, shifted by one frame
            previous = self.stacks[(self._count - 1) % self.capacity]
            self.stacks[slot, :, :, :-c] = previous[:, :, c:]
            self.stacks[slot, :, :, -c:] = frame
        self.episode_start[slot] = self._start
        self.has_next[slot] = False
        self._count += 1
        return slot

    def start_episode(self, frame):
        """The reset observation's newest frame."""
        self._start = self._count
        self._put_frame(frame)

    def add(self, action, reward, terminated, next_frame):
        prev = (self._count - 1) % self.capacity
        self.action[prev] = _tensor(action, self.device, torch.float32)
        self.reward[prev] = float(reward)
        self.not_done[prev] = 0.0 if terminated else 1.0
        self._put_frame(next_frame)
        self.has_next[prev] = True

    @property
    def size(self) -> int:
        return int(self.has_next.sum()) if self._count < self.capacity else self.capacity - 1

    def state_dict(self) -> Dict:
        """The filled part of the buffer and its counters; single uint8 frames (C, H, W), each stack's newest."""
        n = min(self._count, self.capacity)
        c = self.frame_shape[0]
        frames = self.stacks[:n, :, :, -c:].permute(0, 3, 1, 2).contiguous()
        return {"frames": frames.cpu(), "episode_start": self.episode_start[:n].copy(),
                "has_next": self.has_next[:n].copy(), "action": self.action[:n].cpu().clone(),
                "reward": self.reward[:n].cpu().clone(), "not_done": self.not_done[:n].cpu().clone(),
                "count": self._count, "start": self._start}

    def load_state_dict(self, state: Dict) -> None:
        frames = state["frames"]
        n = len(frames)
        if n > self.capacity or tuple(frames.shape[1:]) != self.frame_shape:
            raise ValueError(f"a replay state of {n} frames shaped {tuple(frames.shape[1:])} does not fit "
                             f"a buffer of {self.capacity} frames shaped {self.frame_shape}")
        self.episode_start[:n], self.has_next[:n] = state["episode_start"], state["has_next"]
        for k in ("action", "reward", "not_done"):
            getattr(self, k)[:n] = state[k].to(self.device)
        self._count, self._start = int(state["count"]), int(state["start"])
        # Rebuild each slot's stack from the frames, as the env stacks them (a stack may reach back past
        # the oldest frame kept; such slots are never sampled, see `sample`), a chunk of slots at a time.
        frames = frames.to(self.device)
        absolute = np.arange(max(0, self._count - n), self._count)
        offsets = np.arange(-self.frame_stack + 1, 1)
        start = self.episode_start[absolute % self.capacity]
        steps = np.maximum(absolute[:, None] + offsets[None, :], start[:, None]) % self.capacity
        for i in range(0, len(absolute), 4096):
            rows = torch.from_numpy(steps[i:i + 4096]).to(self.device)
            gathered = frames[rows]                                   # (k, stack, C, H, W)
            slots = torch.from_numpy(absolute[i:i + 4096] % self.capacity).to(self.device)
            self.stacks[slots] = gathered.permute(0, 3, 4, 1, 2).reshape(len(slots), *self.stacks.shape[1:])

    def _stack(self, absolute: np.ndarray) -> torch.Tensor:
        """Stacked frames (B, stack*C, H, W), channels-last, ending at absolute frame counters."""
        slots = torch.from_numpy(absolute % self.capacity).to(self.device)
        return self.stacks.index_select(0, slots).permute(0, 3, 1, 2)

    def sample(self, batch_size: int, rng: np.random.Generator):
        """(obs, action, reward, not_done, next_obs) with a member axis of 1; frames stay uint8."""
        low = max(0, self._count - self.capacity + self.frame_stack)  # as when stacks were built from frames
        valid = None
        while valid is None or len(valid) < batch_size:
            draw = rng.integers(low, self._count - 1, batch_size * 2)
            draw = draw[self.has_next[draw % self.capacity]]
            valid = draw if valid is None else np.concatenate([valid, draw])
        absolute = valid[:batch_size]
        slots = torch.from_numpy(absolute % self.capacity).to(self.device)
        one = lambda a: a.index_select(0, slots).unsqueeze(0)  # noqa: E731
        return (self._stack(absolute).unsqueeze(0), one(self.action), one(self.reward),
                one(self.not_done), self._stack(absolute + 1).unsqueeze(0))
