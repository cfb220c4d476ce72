"""Replay buffers: stacking by index matches the env's stacking; features round-trip."""

import numpy as np
import torch

from tarp_core.rl.replay import FeatureReplay, FrameReplay


def _frame(value):
    return np.full((3, 2, 2), value, np.uint8)


def test_frame_replay_stacks_within_episodes_oldest_first():
    replay = FrameReplay(capacity=100, frame_shape=(3, 2, 2), frame_stack=3, action_dim=1)
    replay.start_episode(_frame(10))           # episode A: frames 10, 11, 12
    replay.add(np.zeros(1), 1.0, False, _frame(11))
    replay.add(np.zeros(1), 1.0, True, _frame(12))
    replay.start_episode(_frame(20))           # episode B: frames 20, 21
    replay.add(np.zeros(1), 2.0, False, _frame(21))
    assert replay.size == 3                    # three transitions; no transition crosses episodes
    stacks = {}
    for _ in range(50):
        obs, action, reward, not_done, next_obs = replay.sample(8, np.random.default_rng(_))
        for o, n, r, d in zip(obs[0], next_obs[0], reward[0], not_done[0]):
            stacks[tuple(o[::3, 0, 0].tolist())] = (tuple(n[::3, 0, 0].tolist()), float(r), float(d))
    assert stacks == {
        (10, 10, 10): ((10, 10, 11), 1.0, 1.0),  # the first frame repeats at an episode start
        (10, 10, 11): ((10, 11, 12), 1.0, 0.0),  # terminated: not_done 0
        (20, 20, 20): ((20, 20, 21), 2.0, 1.0),  # episode B never sees episode A's frames
    }


def test_frame_replay_wraps_around_without_mixing_overwritten_frames():
    replay = FrameReplay(capacity=8, frame_shape=(3, 2, 2), frame_stack=3, action_dim=1)
    replay.start_episode(_frame(0))
    for t in range(1, 30):
        replay.add(np.zeros(1), float(t), False, _frame(t))
    obs, _, reward, _, next_obs = replay.sample(64, np.random.default_rng(0))
    newest, following = obs[0][:, -3, 0, 0].numpy(), next_obs[0][:, -3, 0, 0].numpy()
    assert (following == newest + 1).all()
    oldest = obs[0][:, 0, 0, 0].numpy()
    assert (newest - oldest <= 2).all() and (oldest >= 29 - 7).all()


def test_feature_replay_keeps_members_apart():
    replay = FeatureReplay(capacity=10, members=2, obs_dim=1, action_dim=1)
    for t in range(5):
        replay.add(np.array([[t], [100 + t]]), np.zeros((2, 1)), np.array([t, 100 + t]), np.zeros(2),
                   np.array([[t + 1], [101 + t]]))
    obs, _, reward, not_done, next_obs = replay.sample(16, np.random.default_rng(0))
    assert obs.shape == (2, 16, 1)
    assert (obs[1] - obs[0] == 100).all() and (next_obs[0] - obs[0] == 1).all()
    assert (reward[0] == obs[0][:, 0]).all() and (not_done == 1).all()


def test_frame_replay_state_round_trips_through_single_frames_after_wrapping():
    replay = FrameReplay(capacity=8, frame_shape=(3, 2, 2), frame_stack=3, action_dim=1)
    replay.start_episode(_frame(0))
    for t in range(1, 20):
        replay.add(np.full(1, t, np.float32), float(t), t == 12, _frame(t))
        if t == 12:
            replay.start_episode(_frame(100))
    state = replay.state_dict()
    assert state["frames"].shape == (8, 3, 2, 2)  # checkpoints keep single frames, each slot's newest
    again = FrameReplay(capacity=8, frame_shape=(3, 2, 2), frame_stack=3, action_dim=1)
    again.load_state_dict(state)
    for a, b in zip(replay.sample(32, np.random.default_rng(1)), again.sample(32, np.random.default_rng(1))):
        assert (a == b).all()
    obs = again.sample(64, np.random.default_rng(2))[0][0]
    assert obs.is_contiguous(memory_format=torch.channels_last)  # the layout the encoder's convolutions take


def test_member_batches_keep_the_channels_last_layout_of_image_stacks():
    from tarp_core.rl.replay import cat_members

    replays = [FrameReplay(capacity=8, frame_shape=(3, 2, 2), frame_stack=3, action_dim=1) for _ in range(2)]
    for m, replay in enumerate(replays):
        replay.start_episode(_frame(10 * m))
        for t in range(1, 5):
            replay.add(np.zeros(1), 0.0, False, _frame(10 * m + t))
    parts = [r.sample(4, np.random.default_rng(0))[0] for r in replays]
    joined = cat_members(parts)
    assert joined.shape == (2, 4, 9, 2, 2)
    assert all(joined[m].is_contiguous(memory_format=torch.channels_last) for m in range(2))
    assert torch.equal(joined, torch.cat(parts)) and cat_members(parts[:1]) is parts[0]
