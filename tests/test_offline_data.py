"""The in-memory offline data and its sampler, on small real HDF5 files.

`write_squares` (imported by the other pretraining tests) writes a real dataset file
through the dataset writer: a bright square moves over dark noise, and the action of
each step is the square's position in the current frame (negated for task "walk_back"),
so actions can be learnt from images.
"""

from collections import deque

import numpy as np
import pytest
import torch

from tarp_core.data.hdf5 import DatasetWriter, Episode, validate_dataset
from tarp_core.data.offline import OfflineData, discounted_returns, find_datasets
from tarp_core.errors import BadInput

SIZE = 64
SQUARE = 10


def square_episode(rng, steps, sign=1.0, rewards=True, size=SIZE):
    pos = rng.uniform(0, size - SQUARE, 2)
    vel = rng.uniform(-3, 3, 2)
    frames, positions = [], []
    for _ in range(steps + 1):
        frame = rng.integers(0, 40, (size, size, 3), dtype=np.uint8)
        x, y = pos.astype(int)
        frame[y:y + SQUARE, x:x + SQUARE] = 255
        frames.append(frame)
        positions.append(pos.copy())
        pos += vel
        for i in range(2):  # bounce off the borders
            if not 0 <= pos[i] <= size - SQUARE:
                vel[i] = -vel[i]
                pos[i] = np.clip(pos[i], 0, size - SQUARE)
    positions = np.asarray(positions, np.float32)
    actions = (sign * (positions[:-1] / (size - SQUARE) * 2 - 1)).astype(np.float32)
    return Episode(
        observations=np.stack(frames), actions=actions,
        rewards=actions[:, 0].copy() if rewards else None,
        terminations=np.zeros(steps, bool), truncations=np.eye(1, steps, steps - 1, dtype=bool)[0],
        states=positions, background_ids=np.arange(steps + 1, dtype=np.int32))


def write_squares(path, task="walk", episodes=4, steps=20, rewards=True, seed=0, suite="dmc", size=SIZE,
                  policy="expert"):
    """A real dataset file of square episodes; returns its path."""
    rng = np.random.default_rng(seed)
    attrs = {"suite": suite, "task": task, "policy": policy, "seed": seed, "image_shape": (size, size, 3),
             "action_space": {"type": "box", "shape": [2], "low": [-1, -1], "high": [1, 1]},
             "distractors": "none", "supervision": "rewards" if rewards else "demonstrations"}
    sign = -1.0 if task == "walk_back" else 1.0
    with DatasetWriter(path, attrs) as writer:
        for _ in range(episodes):
            writer.add_episode(square_episode(rng, steps, sign, rewards, size))
    return str(path)


def env_stacks(observations, stack=3):
    """Frame stacks the way the env builds them: the reset frame repeated, oldest first."""
    frames = deque([observations[0]] * stack, maxlen=stack)
    out = [np.concatenate(list(frames), axis=-1)]
    for frame in observations[1:]:
        frames.append(frame)
        out.append(np.concatenate(list(frames), axis=-1))
    return np.stack(out).transpose(0, 3, 1, 2)  # (T+1, stack*C, H, W)


@pytest.fixture
def two_files(tmp_path):
    return [write_squares(tmp_path / "walk-expert.h5", "walk", episodes=3, steps=7, seed=1),
            write_squares(tmp_path / "stand-expert.h5", "stand", episodes=2, steps=5, seed=2, rewards=False)]


def test_load_keeps_one_copy_of_frames_and_sorted_task_ids(two_files):
    data = OfflineData.load(two_files, frame_stack=3)
    info = data.info
    assert info.tasks == ("stand", "walk")
    assert info.file_tasks == ("walk", "stand")
    assert info.steps == 3 * 7 + 2 * 5 and info.episodes == 5
    assert data.frames.shape == (3 * 8 + 2 * 6, 3, SIZE, SIZE) and data.frames.dtype == torch.uint8
    assert info.file_has_rewards == (True, False) and not info.has_rewards
    assert info.supervision == ("rewards", "demonstrations")
    assert info.action_dim == 2 and not info.discrete
    assert info.action_mean.shape == (2, 2)


def test_stacks_match_the_envs_reset_stacking(two_files):
    data = OfflineData.load(two_files, frame_stack=3)
    from tarp_core.data.hdf5 import open_dataset

    with open_dataset(two_files[0]) as ds:
        episodes = [ds.episode(i) for i in range(ds.num_episodes)]
    for e, ep in enumerate(episodes):
        first, last = data.episode_frames[e]
        expected = env_stacks(ep.observations)
        frame = torch.arange(first, last + 1)
        got = data.stack(frame, torch.full_like(frame, first)).numpy()
        np.testing.assert_array_equal(got, expected)


def test_sample_gives_consistent_steps(two_files):
    data = OfflineData.load(two_files, frame_stack=3, gamma=0.5)
    batch = data.sample(64, torch.Generator().manual_seed(0), positive_offset=3, horizon=4, next_obs=True)
    assert batch["obs"].shape == (64, 9, SIZE, SIZE) and batch["obs"].dtype == torch.uint8
    assert batch["action"].shape == (64, 2) and batch["task"].dtype == torch.int64
    assert set(batch["task"].tolist()) == {0, 1}
    # Only walk has rewards: the batch says which rewards are real.
    assert torch.equal(batch["reward_mask"], batch["task"] == 1)
    assert batch["positive_obs"].shape == batch["obs"].shape
    assert batch["obs_seq"].shape == (64, 5, 9, SIZE, SIZE)
    assert batch["actions_seq"].shape == (64, 4, 2) and batch["mask_seq"].shape == (64, 4)
    # The sequence starts at the sampled step, and the next observation is its second entry.
    assert torch.equal(batch["obs_seq"][:, 0], batch["obs"])
    assert torch.equal(batch["actions_seq"][:, 0], batch["action"])
    assert torch.equal(batch["obs_seq"][:, 1], batch["next_obs"])
    # The square's position (the action) is read off the newest frame of the stack.
    newest = batch["obs"][:, -3:].float().mean(1)
    assert (newest > 200).any(-1).any(-1).all()


def test_positive_is_k_steps_ahead_clipped_at_episode_end(tmp_path):
    path = write_squares(tmp_path / "walk-expert.h5", "walk", episodes=1, steps=5)
    data = OfflineData.load([path], frame_stack=1)
    batch = data.sample(200, torch.Generator().manual_seed(1), positive_offset=3, horizon=3)
    frames = data.frames.flatten(1).float()
    index = lambda x: torch.cdist(x.flatten(1).float(), frames).argmin(1)  # noqa: E731
    t, positive = index(batch["obs"]), index(batch["positive_obs"])
    assert torch.equal(positive, torch.clamp(t + 3, max=5))
    remaining = 5 - t
    assert torch.equal(batch["mask_seq"], (torch.arange(3) < remaining[:, None]).float())


def test_discounted_returns():
    np.testing.assert_allclose(discounted_returns(np.array([1.0, 0.0, 2.0]), 0.5), [1.5, 1.0, 2.0])
    path_returns = discounted_returns(np.ones(4, np.float32), 0.4)
    assert path_returns[0] == pytest.approx(1 + 0.4 + 0.16 + 0.064)


def test_returns_are_computed_per_episode_at_load(tmp_path):
    path = write_squares(tmp_path / "walk-expert.h5", "walk", episodes=2, steps=6)
    data = OfflineData.load([path], gamma=0.4)
    s = data.step_arrays
    for first in (0, 6):
        r = s["reward"][first:first + 6].numpy()
        np.testing.assert_allclose(s["return"][first:first + 6].numpy(), discounted_returns(r, 0.4), rtol=1e-6)


def test_bad_inputs(tmp_path, two_files):
    with pytest.raises(BadInput, match="not found"):
        find_datasets([str(tmp_path / "missing.h5")])
    (tmp_path / "empty").mkdir()
    with pytest.raises(BadInput, match="no dataset files"):
        find_datasets([str(tmp_path / "empty")])
    assert find_datasets([str(tmp_path)]) == sorted(two_files)
    small = write_squares(tmp_path / "small" / "run-expert.h5", "run", episodes=1, steps=3, size=32)
    with pytest.raises(BadInput, match="one image size"):
        OfflineData.load(two_files + [small])
    (tmp_path / "junk.h5").write_bytes(b"not hdf5")
    with pytest.raises(BadInput, match="not an HDF5 file"):
        OfflineData.load([str(tmp_path / "junk.h5")])


def test_default_datasets_prefer_expert_files(tmp_path):
    from tarp_core.data.offline import default_datasets, default_suite
    from tarp_core.envs import get_suite

    root = tmp_path / "datasets"
    dmc = get_suite("dmc")
    assert default_suite(root) == "dmc"  # nothing collected yet
    write_squares(root / "dmc" / "walk-expert.h5", "walk", episodes=1, steps=2)
    write_squares(root / "dmc" / "walk-random.h5", "walk", episodes=1, steps=2, policy="random")
    write_squares(root / "dmc" / "walk_back-random.h5", "walk_back", episodes=1, steps=2, policy="random")
    with pytest.raises(BadInput, match=r"pretrain task stand in .*dmc/ \(found data for walk, walk_back\); "
                                       r"run `tarp collect --env dmc"):
        default_datasets(dmc, root)
    write_squares(root / "dmc" / "stand-noisy.h5", "stand", episodes=1, steps=2, policy="noisy:0.3")
    assert [p.rsplit("/", 1)[1] for p in default_datasets(dmc, root)] == [
        "stand-noisy.h5", "walk-expert.h5", "walk_back-random.h5"]
    assert default_suite(root) == "dmc"
    write_squares(root / "metaworld" / "reach-expert.h5", "reach", episodes=1, steps=2, suite="metaworld")
    with pytest.raises(BadInput, match=r"several suites .*\(dmc, metaworld\); choose one with --env"):
        default_suite(root)


def test_default_datasets_match_the_task_attribute_not_a_name_prefix(tmp_path):
    """Meta-World's task names are prefixes of one another: button-press must not pick up the target
    task button-press-wall's file, nor push the file of push-wall; a file is chosen by its task attribute."""
    from tarp_core.data.offline import default_datasets
    from tarp_core.envs import get_suite

    metaworld = get_suite("metaworld")
    folder = tmp_path / "datasets" / "metaworld"
    for task in metaworld.pretrain_tasks:
        if task != "push":
            write_squares(folder / f"{task}-expert.h5", task, episodes=1, steps=2, suite="metaworld")
    for task in ("button-press-wall", "plate-slide-back-side", "handle-press-side"):  # target tasks
        write_squares(folder / f"{task}-expert.h5", task, episodes=1, steps=2, suite="metaworld")
    write_squares(folder / "push-expert.h5", "push-wall", episodes=1, steps=2, suite="metaworld")  # misnamed
    with pytest.raises(BadInput, match="no metaworld datasets for pretrain task push in"):
        default_datasets(metaworld, tmp_path / "datasets")
    write_squares(folder / "collected-later.h5", "push", episodes=1, steps=2, suite="metaworld")
    chosen = default_datasets(metaworld, tmp_path / "datasets")
    names = sorted(p.rsplit("/", 1)[1] for p in chosen)
    assert names == sorted([f"{t}-expert.h5" for t in metaworld.pretrain_tasks if t != "push"]
                           + ["collected-later.h5"])
    assert not set(metaworld.target_tasks) & {validate_dataset(p)["task"] for p in chosen}




def test_batches_weigh_every_task_the_same_whatever_its_share_of_the_data(tmp_path):
    """The paper's losses sum over tasks: a task with a tenth of the steps still gets half of each batch
    (the default), and every step of a task is drawn alike; draw="step" keeps the old per-step weights."""
    files = [write_squares(tmp_path / "walk-expert.h5", "walk", episodes=9, steps=20, seed=1),
             write_squares(tmp_path / "stand-expert.h5", "stand", episodes=1, steps=20, seed=2)]
    data = OfflineData.load(files)
    stand = data.info.tasks.index("stand")
    n = 20_000
    by_task = data.sample(n, torch.Generator().manual_seed(0))
    assert abs(float((by_task["task"] == stand).float().mean()) - 0.5) < 0.02
    steps = data.draw_steps(n, torch.Generator().manual_seed(1))
    stand_steps = steps[data.step_arrays["task"][steps] == stand]
    counts = torch.bincount(stand_steps, minlength=data.num_steps)[data.step_arrays["task"] == stand]
    assert len(counts) == 20 and counts.min() > 0.7 * counts.float().mean()  # uniform within the task
    by_step = data.sample(n, torch.Generator().manual_seed(0), draw="step")
    assert abs(float((by_step["task"] == stand).float().mean()) - 0.1) < 0.02
    with pytest.raises(BadInput, match="unknown sampling 'episode'; accepted: task, step"):
        data.sample(4, torch.Generator(), draw="episode")


def test_a_folder_of_suite_folders_names_them(tmp_path):
    (tmp_path / "datasets" / "dmc").mkdir(parents=True)
    (tmp_path / "datasets" / "dmc" / "walk-expert.h5").write_bytes(b"")
    with pytest.raises(BadInput, match=r"no dataset files \(\*.h5\) in folder .*datasets \(its subfolders hold "
                                        r"some: name one of .*datasets/dmc\)"):
        find_datasets([str(tmp_path / "datasets")])
    (tmp_path / "empty").mkdir()
    with pytest.raises(BadInput, match=r"in folder .*empty$"):
        find_datasets([str(tmp_path / "empty")])


def test_the_recorded_frame_stack_is_the_files_and_must_agree(tmp_path):
    from tarp_core.data.offline import dataset_attrs, recorded_frame_stack

    stack2 = tmp_path / "walk-stack2.h5"
    rng = np.random.default_rng(0)
    attrs = {"suite": "dmc", "task": "walk", "policy": "expert", "seed": 0, "image_shape": (SIZE, SIZE, 3),
             "action_space": {"type": "box", "shape": [2], "low": [-1, -1], "high": [1, 1]},
             "distractors": "none", "supervision": "rewards", "frame_stack": 2}
    with DatasetWriter(stack2, attrs) as writer:
        writer.add_episode(square_episode(rng, 5))
    unrecorded = write_squares(tmp_path / "stand-expert.h5", task="stand", episodes=1, steps=5)
    assert recorded_frame_stack(dataset_attrs([stack2]), default=3) == 2
    assert recorded_frame_stack(dataset_attrs([unrecorded]), default=3) == 3  # no attribute: the suite's
    with pytest.raises(BadInput, match=r"different frame stacks: .*walk-stack2.h5 \(2\), .*stand-expert.h5 \(3\)"):
        recorded_frame_stack(dataset_attrs([stack2, unrecorded]), default=3)
    assert OfflineData.load([str(stack2)], frame_stack=2).info.frame_stack == 2
