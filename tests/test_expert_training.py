"""State-based expert training on the off-policy loop: weights saved, better-only replacement, early stop,
and a killed run that continues from its checkpoints to the rows of an uninterrupted one."""

import numpy as np
import pytest
import torch

from tarp_core.config import expert_config
from tarp_core.errors import BadInput
from tarp_core.policies.expert import StateActorPolicy, load_expert_file
from tarp_core.rl.resume_state import RESUME_FILE
from tarp_core.runs import expert
from tarp_core.store import Store

TINY = {"steps": 300, "sac.initial_steps": 100, "eval_every": 150, "eval_episodes": 1, "sac.hidden": 32,
        "sac.batch_size": 32}


def _spec(tmp_path, **fields):
    return expert.ExpertSpec("dmc", ("stand",), overrides=dict(TINY), out="w", workspace=tmp_path, **fields)


def _rows(store, run_id, name):
    return [(m.step, m.value) for m in store.metrics(run_id, name)]


class _KilledAt:
    """A progress callback that interrupts the run once it passes `steps` (agent steps)."""

    def __init__(self, steps):
        self.steps = steps

    def __call__(self, label, step, total, **fields):
        if step >= self.steps:
            raise KeyboardInterrupt


def test_a_killed_expert_run_continues_to_the_rows_of_an_uninterrupted_one(tmp_path):
    whole = Store(f"sqlite:///{tmp_path / 'whole.db'}")
    uninterrupted = expert.run(_spec(tmp_path / "a"), whole)

    store = Store(f"sqlite:///{tmp_path / 'runs.db'}")
    with pytest.raises(KeyboardInterrupt):  # past the checkpoint at agent step 150
        expert.run(_spec(tmp_path / "b"), store, progress=_KilledAt(200))
    (killed,) = store.list_runs(kind="expert")
    assert store.get_run(killed.id).status == "interrupted"
    state = tmp_path / "b" / "checkpoints" / "expert-dmc-stand-seed0"
    assert (state / "stand" / RESUME_FILE).is_file()

    resumed = expert.run(_spec(tmp_path / "b"), store)
    assert resumed.run_id == killed.id and store.get_run(killed.id).status == "completed"
    for name in ("stand/eval_return", "stand/train_return", "stand/sac/critic_loss"):
        assert _rows(store, killed.id, name) == _rows(whole, uninterrupted.run_id, name), name
    assert [step for step, _ in _rows(store, killed.id, "stand/eval_return")] == [0, 150, 300]  # agent steps
    assert not (state / "stand" / RESUME_FILE).exists()  # a completed run leaves nothing to continue
    assert resumed.result["stand"]["eval_return"] == uninterrupted.result["stand"]["eval_return"]
    assert load_expert_file(resumed.result["stand"]["path"]).eval_return == resumed.result["stand"]["eval_return"]


def test_only_its_own_run_continues_a_state_folder(tmp_path):
    store = Store(f"sqlite:///{tmp_path / 'runs.db'}")
    with pytest.raises(KeyboardInterrupt):
        expert.run(_spec(tmp_path, state="state"), store, progress=_KilledAt(200))
    state = tmp_path / "state"
    with pytest.raises(BadInput, match="with another config"):
        expert.open_expert_run(store, state, expert_config(dict(TINY, steps=450)), explicit=True, suite="dmc",
                               tasks=["stand"], seed=0)
    other = Store(f"sqlite:///{tmp_path / 'other.db'}")
    with pytest.raises(BadInput, match="not of this store"):
        expert.open_expert_run(other, state, expert_config(TINY), explicit=True, suite="dmc", tasks=["stand"],
                               seed=0)
    fresh, folder, resumed = expert.open_expert_run(other, state, expert_config(TINY), explicit=False, suite="dmc",
                                                    tasks=["stand"], seed=0)
    assert folder == tmp_path / f"state-run1-{other.uid[:8]}" and not resumed  # a folder of its own beside it
    fresh.finish("interrupted")
    (tmp_path / "train.pt").write_bytes(b"")  # a state file of the loop before
    with pytest.raises(BadInput, match="is a file; an expert's training state is a folder"):
        expert.run(_spec(tmp_path, state="train.pt"), store)


def test_a_worse_expert_does_not_replace_a_better_one_unless_overwritten(tmp_path):
    store = Store(f"sqlite:///{tmp_path / 'runs.db'}")
    first = expert.run(_spec(tmp_path), store)
    path = first.result["stand"]["path"]
    payload = torch.load(path, weights_only=True)
    payload["eval_return"] = 1e9  # an expert no tiny run beats
    torch.save(payload, path)
    again = expert.run(_spec(tmp_path), store)
    assert again.result["stand"]["eval_return"] == 1e9 and load_expert_file(path).eval_return == 1e9
    replaced = expert.run(_spec(tmp_path, overwrite=True), store)
    assert replaced.result["stand"]["eval_return"] < 1e9 and load_expert_file(path).eval_return < 1e9


def test_training_stops_once_every_task_reaches_stop_at_return(tmp_path):
    store = Store(f"sqlite:///{tmp_path / 'runs.db'}")
    spec = expert.ExpertSpec("dmc", ("stand", "walk"), overrides=dict(TINY, stop_at_return=-1.0), out="w",
                             workspace=tmp_path)
    outcome = expert.run(spec, store)
    assert {task: info["agent_steps"] for task, info in outcome.result.items()} == {"stand": 0, "walk": 0}
    assert [step for step, _ in _rows(store, outcome.run_id, "walk/eval_return")] == [0]
    assert store.get_run(outcome.run_id).status == "completed"


def test_an_expert_acts_in_the_bounds_it_was_trained_in():
    from tarp_core.nets.batched import BatchedMLP

    net = BatchedMLP(1, 3, 8, 4, 1)
    payload = {"actor": net.state_dict(), "state_dim": 3, "action_dim": 2, "hidden": 8, "layers": 1}
    unit = StateActorPolicy(payload, "unit")  # a file from before bounds were recorded acts in [-1, 1]
    scaled = StateActorPolicy(dict(payload, action_low=[0.0, -4.0], action_high=[2.0, 4.0]), "scaled")
    info = {"state": np.array([0.3, -0.2, 0.5], np.float32)}
    tanh = unit.act(None, info)
    assert np.all(np.abs(tanh) <= 1.0)
    np.testing.assert_allclose(scaled.act(None, info), [tanh[0] + 1.0, 4.0 * tanh[1]], rtol=1e-6)


def test_a_suite_of_discrete_actions_is_refused_before_a_run_opens(tmp_path):
    from tarp_core.envs import get_suite

    store = Store(f"sqlite:///{tmp_path / 'runs.db'}")
    task = get_suite("doom").pretrain_tasks[0]
    with pytest.raises(BadInput, match="need continuous actions; suite doom"):
        expert.run(expert.ExpertSpec("doom", (task,), overrides=dict(TINY), workspace=tmp_path), store)
    assert store.list_runs(kind="expert") == []
