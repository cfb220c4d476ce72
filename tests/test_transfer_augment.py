"""An encoder trained by RL sees randomly shifted frames by default (issue 33, as the paper's code crops its
scratch baseline); frozen encoders and the oracle see none; `sac.augment=none` is the first study's protocol."""

import numpy as np
import pytest
import torch

from tarp_core.errors import BadInput
from tarp_core.objectives.augment import random_shift, shift_frames
from tarp_core.runs.transfer import TransferSpec, keys, learner_config, recorded_config, run
from tarp_core.store import Store

from helpers import one_thread  # noqa: F401 - fixture

TINY = {"steps": 200, "sac.initial_steps": 80, "eval_every": 100, "eval_episodes": 1, "sac.hidden": 32,
        "sac.batch_size": 8, "eval_episode_steps": 10, "episode_steps": 40, "log_every": 5,
        "sac.buffer_size": 200}


@pytest.fixture
def store(tmp_path):
    return Store(f"sqlite:///{tmp_path}/runs.db")


def spec(tmp_path, encoder="scratch", **overrides):
    return TransferSpec("dmc", encoder, task="run", seeds=(0,), distractors="none", overrides={**TINY, **overrides},
                        workspace=str(tmp_path))


def test_a_channels_last_batch_is_shifted_in_its_own_layout():
    frames = torch.randint(0, 255, (5, 9, 16, 16), dtype=torch.uint8)
    shifts = torch.randint(-4, 5, (5, 2))
    last = frames.contiguous(memory_format=torch.channels_last)
    moved = shift_frames(last, shifts)
    assert moved.is_contiguous(memory_format=torch.channels_last)
    assert torch.equal(moved, shift_frames(frames, shifts))
    gen = torch.Generator().manual_seed(1)
    assert torch.equal(random_shift(frames, 4, gen), shift_frames(frames, torch.randint(
        -4, 5, (5, 2), generator=torch.Generator().manual_seed(1))))


def test_scratch_trains_on_shifted_frames_and_none_is_the_old_protocol(store, tmp_path, one_thread):  # noqa: F811
    [shifted] = run(spec(tmp_path / "a"), store)
    [plain] = run(spec(tmp_path / "b", **{"sac.augment": "none"}), store)
    assert store.get_run(shifted.run_id).config["sac.augment"] == "shift"
    losses = [np.array(store.metric_series([o.run_id], "sac/critic_loss")[o.run_id][1]) for o in (shifted, plain)]
    assert len(losses[0]) == len(losses[1]) >= 5
    assert not np.allclose(losses[0], losses[1])
    # The first study recorded no sac.augment: "none" keeps the key such a run has.
    old = recorded_config(spec(tmp_path), learner_config(spec(tmp_path, **{"sac.augment": "none"})))
    old.pop("sac.augment")
    from tarp_core.runs.spec import spec_key

    assert keys(spec(tmp_path, **{"sac.augment": "none"}), store)[0] == spec_key("transfer", None, "dmc", "run", 0,
                                                                                  old, [], store)
    assert keys(spec(tmp_path), store) != keys(spec(tmp_path, **{"sac.augment": "none"}), store)


def test_frozen_and_oracle_transfers_see_no_shift(tmp_path, store):
    assert learner_config(spec(tmp_path, "oracle"))["sac.augment"] == "none"
    with pytest.raises(BadInput, match="sac.augment=shift shifts the frames of an encoder trained by RL"):
        learner_config(spec(tmp_path, "oracle", **{"sac.augment": "shift"}))
    with pytest.raises(BadInput, match="unknown sac.augment 'crop'; accepted: shift, none"):
        learner_config(spec(tmp_path, **{"sac.augment": "crop"}))


def test_ppo_records_no_shift_for_frozen_features_and_the_oracle_and_refuses_one():
    assert learner_config(TransferSpec("doom", encoder="scratch"))["ppo.augment"] == "shift"
    assert learner_config(TransferSpec("doom", encoder="oracle"))["ppo.augment"] == "none"
    with pytest.raises(BadInput, match="ppo.augment=shift shifts the frames of an encoder trained by RL"):
        learner_config(TransferSpec("doom", encoder="oracle", overrides={"ppo.augment": "shift"}))
