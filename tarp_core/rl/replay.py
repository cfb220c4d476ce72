"""Replay buffers. Features (or states) are stored as float32 rows; images as single
uint8 frames, stacked by index when a batch is formed (so a frame is stored once).
Both keep a leading member axis so lockstep agents share one buffer and one index draw.
"""

import numpy as np
import torch


class FeatureReplay:
    """Transitions of M lockstep members with vector observations: (N, M, D) arrays."""

    def __init__(self, capacity: int, members: int, obs_dim: int, action_dim: int):
        self.capacity, self.members = capacity, members
        self.obs = np.zeros((capacity, members, obs_dim), np.float32)
        self.next_obs = np.zeros((capacity, members, obs_dim), np.float32)
        self.action = np.zeros((capacity, members, action_dim), np.float32)
        self.reward = np.zeros((capacity, members), np.float32)
        self.not_done = np.zeros((capacity, members), np.float32)
        self.size = 0
        self._next = 0

    def add(self, obs, action, reward, terminated, next_obs):
        """One step of every member: obs (M, D), action (M, A), reward (M,), terminated (M,)."""
        i = self._next
        self.obs[i], self.action[i], self.reward[i] = obs, action, reward
        self.not_done[i] = 1.0 - np.asarray(terminated, np.float32)
        self.next_obs[i] = next_obs
        self._next = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def state_dict(self) -> dict:
        keys = ("obs", "next_obs", "action", "reward", "not_done")
        return {**{k: getattr(self, k)[:self.size].copy() for k in keys}, "size": self.size, "next": self._next}

    def load_state_dict(self, state: dict) -> None:
        for k in ("obs", "next_obs", "action", "reward", "not_done"):
            getattr(self, k)[:state["size"]] = state[k]
        self.size, self._next = int(state["size"]), int(state["next"])

    def sample(self, batch_size: int, rng: np.random.Generator):
        """(obs, action, reward, not_done, next_obs) tensors shaped (M, B, ...)."""
        idx = rng.integers(0, self.size, batch_size)
        pick = lambda a: torch.from_numpy(np.ascontiguousarray(np.swapaxes(a[idx], 0, 1)))  # noqa: E731
        return pick(self.obs), pick(self.action), pick(self.reward), pick(self.not_done), pick(self.next_obs)


class FrameReplay:
    """Image transitions of one agent. Slot i holds the newest frame after step i; a
    stacked observation gathers the `frame_stack` newest frames of its own episode
    (the episode's first frame repeats at its start, as the env's reset stacking does)."""

    def __init__(self, capacity: int, frame_shape, frame_stack: int, action_dim: int):
        self.capacity, self.frame_stack = capacity, frame_stack
        self.frames = np.zeros((capacity, *frame_shape), np.uint8)
        self.episode_start = np.zeros(capacity, np.int64)  # absolute slot counter of the episode's first frame
        self.action = np.zeros((capacity, action_dim), np.float32)
        self.reward = np.zeros(capacity, np.float32)
        self.not_done = np.zeros(capacity, np.float32)
        self.has_next = np.zeros(capacity, bool)  # slot i is the start of a stored transition i -> i+1
        self._count = 0  # absolute number of frames written
        self._start = 0

    def _put_frame(self, frame) -> int:
        slot = self._count % self.capacity
        self.frames[slot] = frame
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
        self.action[prev], self.reward[prev] = action, reward
        self.not_done[prev] = 0.0 if terminated else 1.0
        self._put_frame(next_frame)
        self.has_next[prev] = True

    @property
    def size(self) -> int:
        return int(self.has_next.sum()) if self._count < self.capacity else self.capacity - 1

    def _stack(self, absolute: np.ndarray) -> np.ndarray:
        """Stacked frames (B, stack*C, H, W) ending at absolute frame counters."""
        offsets = np.arange(-self.frame_stack + 1, 1)
        start = self.episode_start[absolute % self.capacity]
        steps = np.maximum(absolute[:, None] + offsets[None, :], start[:, None])
        frames = self.frames[steps % self.capacity]  # (B, stack, C, H, W)
        return frames.reshape(len(absolute), -1, *frames.shape[3:])

    def sample(self, batch_size: int, rng: np.random.Generator):
        """(obs, action, reward, not_done, next_obs) with a member axis of 1; frames stay uint8."""
        low = max(0, self._count - self.capacity + self.frame_stack)  # older frames may be overwritten
        valid = None
        while valid is None or len(valid) < batch_size:
            draw = rng.integers(low, self._count - 1, batch_size * 2)
            draw = draw[self.has_next[draw % self.capacity]]
            valid = draw if valid is None else np.concatenate([valid, draw])
        absolute = valid[:batch_size]
        slots = absolute % self.capacity
        t = lambda a: torch.from_numpy(np.ascontiguousarray(a)).unsqueeze(0)  # noqa: E731
        return (t(self._stack(absolute)), t(self.action[slots]), t(self.reward[slots]),
                t(self.not_done[slots]), t(self._stack(absolute + 1)))
