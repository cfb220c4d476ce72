"""SQIL transfer: it learns from expert demonstrations (reward 1) against its own steps (reward 0),
records algo and its demo dataset in the run, and the CLI refuses what it cannot run."""

import os

import numpy as np
import pytest
import torch

from tarp_core.config import sqil_config
from tarp_core.data.offline import OfflineData
from tarp_core.encoders import save_encoder
from tarp_core.envs import make
from tarp_core.errors import BadInput
from tarp_core.nets import ConvEncoder
from tarp_core.rl.sac import SAC
from tarp_core.rl.sqil import SQILDemos, encode_frames
from tarp_core.runs.transfer import TransferSpec, run
from tarp_core.runs.transfer.learners import checkpoint_folder
from tarp_core.runs.collect import collect
from tarp_core.store import Store
from tarp_core.encoders import load_weights

from helpers import one_thread, run_tarp  # noqa: F401

TINY = {"steps": 1500, "sac.initial_steps": 100, "eval_every": 750, "eval_episodes": 1, "sac.hidden": 64,
        "sac.batch_size": 64, "sac.update_every": 1, "eval_episode_steps": 20}


@pytest.fixture(autouse=True)
def _one_thread(one_thread):
    yield


@pytest.fixture(scope="module")
def demo_store(tmp_path_factory):
    """A store holding two short walker-run expert demonstration episodes (no rewards in the file)."""
    root = tmp_path_factory.mktemp("sqil")
    store = Store(f"sqlite:///{root}/runs.db")
    path = collect("dmc", "run", "expert", episodes=2, out_dir=root / "datasets", distractors="none",
                   supervision="demonstrations", store=store, max_steps=100)
    return root, store, str(path)


def transfer(store, workspace, source, overrides, algo="sqil", demos=(), seed=0, features=None) -> int:
    """One seed's transfer of dmc task run through the run layer (SQIL by default: the sqil preset at
    size small with `overrides`; `demos` default to the store's newest expert dataset of the task)."""
    [outcome] = run(TransferSpec("dmc", source, task="run", seeds=(seed,), algo=algo, distractors="none",
                                 overrides=overrides, demos=demos, workspace=workspace, features=features), store)
    return outcome.run_id


def _q(sac, states, actions):
    with torch.no_grad():
        return float(sac._q(sac.critic, states[None], actions[None]).min(0).values.mean())


def test_sqil_values_demonstrated_steps_above_its_own(demo_store, tmp_path):
    """After 750 agent steps the critic rates the expert's (state, action) pairs far above random steps
    like the agent's first ones: the rewards are 1 and 0, not the env's. Measured: the agent's steps
    at 0.26 of the demos' value when run alone, 0.72 after the rest of the suite (the outcome depends on
    process state not yet pinned down); with reward 1 on every step (the labels not applied) ~0.98."""
    root, store, path = demo_store
    run_id = transfer(store, tmp_path, "oracle", TINY, demos=(path,))
    saved = load_weights(checkpoint_folder(tmp_path / "checkpoints", store, run_id) / "agent.pt")
    data = OfflineData.load([path])
    frame = data.step_arrays["frame"].numpy()
    demo_states, demo_actions = torch.from_numpy(data.states[frame]), data.step_arrays["action"]
    sac = SAC(demo_states.shape[1], demo_actions.shape[1], saved["config"])
    sac.load_state_dict(saved["sac"])

    env = make("dmc", "run", seed=5, distractors="none", observation="state")  # steps like its initial random ones
    env.action_space.seed(5)
    _, info = env.reset(seed=5)
    states, actions = [], []
    for _ in range(100):
        actions.append(env.action_space.sample())
        states.append(info["state"])
        info = env.step(actions[-1])[-1]
    own = _q(sac, torch.tensor(np.array(states), dtype=torch.float32), torch.tensor(np.array(actions)))
    demo = _q(sac, demo_states, demo_actions)
    assert demo > 1.0 and own < 0.85 * demo, (demo, own)
    steps, returns = store.metric_series([run_id], "eval/return")[run_id]
    assert list(steps) == [0, 750, 1500] and np.all(np.isfinite(returns))  # the true task return, evaluated


def test_frozen_encoder_run_records_algo_and_demo_dataset(demo_store, tmp_path):
    root, store, path = demo_store
    torch.manual_seed(0)
    encoder = save_encoder(tmp_path / "enc" / "encoder.pt", ConvEncoder(), method="tarp-bc", run_id=None)
    overrides = dict(TINY, steps=300, eval_every=300)  # frames: keep it short
    # demos: the store's newest expert dataset of run; raw features: the file has no pretraining data here
    run_id = transfer(store, tmp_path, str(encoder), overrides, features="raw")
    record = store.get_run(run_id)
    assert record.status == "completed" and record.method == "tarp-bc" and record.kind == "transfer"
    assert record.config["algo"] == "sqil" and record.config["representation"] == "frozen"
    assert record.config["demos"] == os.path.abspath(path) and record.config["sqil.demo_fraction"] == 0.5
    assert [d.path for d in store.run_datasets(run_id)] == [os.path.abspath(path)]
    agent = load_weights(checkpoint_folder(tmp_path / "checkpoints", store, run_id) / "agent.pt")
    assert not any(k.startswith("encoder") for k in agent["sac"])  # demo and agent features replayed

    sac_run = transfer(store, tmp_path, "oracle", dict(TINY, steps=200, eval_every=200), algo="sac")
    assert store.get_run(sac_run).config["algo"] == "sac" and store.run_datasets(sac_run) == []


def test_scratch_encoder_trains_on_demo_and_agent_frame_stacks(demo_store, tmp_path):
    """A trained encoder (scratch) replays uint8 frame stacks from both the demos and its own steps."""
    _, store, path = demo_store
    overrides = dict(TINY, steps=300, eval_every=300, **{"sac.hidden": 32, "sac.batch_size": 16})
    run_id = transfer(store, tmp_path, "scratch", overrides, demos=(path,))
    record = store.get_run(run_id)
    assert record.status == "completed" and record.config["representation"] == "trained"
    assert record.method == "scratch"
    agent = load_weights(checkpoint_folder(tmp_path / "checkpoints", store, run_id) / "agent.pt")
    assert any(k.startswith("encoders.0.") for k in agent["sac"])  # the encoder trained with the critic


def test_demo_features_are_the_encoder_on_env_frame_stacks(demo_store):
    """Demo frames are encoded in batches of stacks; each equals the encoder on that one stack."""
    _, _, path = demo_store
    data = OfflineData.load([path], frame_stack=3)
    encoder = ConvEncoder().eval()
    features = encode_frames(data, encoder, batch=7)
    first, last = data.episode_frames[1]
    for f in (first, first + 1, last):  # the episode's first frame repeats at its start
        stack = data.stack(torch.tensor([f]), torch.tensor([first]))
        with torch.no_grad():
            assert torch.allclose(torch.from_numpy(features[f]), encoder(stack)[0], atol=1e-5)
    assert data.stack(torch.tensor([first]), torch.tensor([first]))[0, :3].equal(data.frames[first])


DMC_ENV = {"image_size": 64, "frame_stack": 3, "action_repeat": 2}  # what resolve_representation gives on dmc


def test_batches_are_half_demos_with_reward_one(demo_store):
    from tarp_core.rl.replay import FeatureReplay

    _, store, path = demo_store
    with pytest.raises(BadInput, match="holds dmc task run, but SQIL's target is dmc task walk"):
        SQILDemos(path, sqil_config("dmc")).prepare("dmc", "walk", DMC_ENV, channels=3)
    with pytest.raises(BadInput, match="demo_fraction"):
        SQILDemos(path, {"sqil.demo_fraction": 1.0})
    demos = SQILDemos(path, {"sqil.demo_fraction": 0.5})
    with pytest.raises(BadInput, match="has 64x64x3 frames, the dmc env 32x32x3"):
        demos.prepare("dmc", "run", dict(DMC_ENV, image_size=32), channels=3)
    demos.prepare("dmc", "run", DMC_ENV, channels=3)

    from tarp_core.rl.representation import Representation

    class Agent:  # the oracle agent's view: states, actions already in [-1, 1]
        rep = Representation("oracle", "oracle")
        state_dim = demos.data.states.shape[1]
        low, high = -np.ones(6, np.float32), np.ones(6, np.float32)

        def normalise(self, a):
            return a

    demos.attach(Agent())
    own = FeatureReplay(10, 1, Agent.state_dim, 6)
    for _ in range(10):
        own.add(np.full((1, Agent.state_dim), 7.0), np.zeros((1, 6)), np.array([5.0]), np.array([False]),
                np.full((1, Agent.state_dim), 7.0))
    obs, action, reward, not_done, next_obs = demos.sample(own, 32, np.random.default_rng(0))
    assert obs.shape == (1, 32, Agent.state_dim) and action.shape == (1, 32, 6)
    is_own = (obs[0] == 7.0).all(-1)
    assert int(is_own.sum()) == 16 and not is_own[:16].any()
    assert reward[0, :16].eq(1).all() and reward[0, 16:].eq(0).all()  # the env reward 5 is never used


def tarp(args, cwd):
    """The real entry point in a fresh process, so that exit codes are the ones users see."""
    return run_tarp(cwd, *args, timeout=300)


def invoke(cwd, monkeypatch, *args):
    """`tarp transfer` in this process (BadInput surfaces as the result's exception)."""
    from typer.testing import CliRunner

    from tarp_cli.context import state
    from tarp_cli.main import app

    monkeypatch.chdir(cwd)
    monkeypatch.setattr(state, "_store", None)  # the store of this test's --db, not a cached one
    return CliRunner().invoke(app, ["--db", f"sqlite:///{cwd}/runs.db", "transfer", "--threads", "1", *args])


def _one_line_error(result, *fragments):
    assert result.returncode == 2, result.stderr
    lines = [line for line in result.stderr.strip().splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in result.stderr, result.stderr
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


def test_cli_exits_2_without_demos_and_on_doom(tmp_path):
    _one_line_error(tarp(["transfer", "--algo", "sqil", "--encoder", "oracle", "--task", "run"], tmp_path),
                    "no expert demonstrations", "tarp collect --env dmc --tasks run --policy expert "
                                                "--supervision demonstrations")
    _one_line_error(tarp(["transfer", "--env", "doom", "--algo", "sqil", "--encoder", "scratch"], tmp_path),
                    "discrete actions")
    assert Store(f"sqlite:///{tmp_path}/runs.db").list_runs() == []  # no run was started


@pytest.mark.parametrize("args, message", [
    (["--algo", "sqil", "--encoder", "policy-transfer"], "policy-transfer"),
    (["--encoder", "oracle", "--demos", "x.h5"], "--demos is for --algo sqil"),
    (["--algo", "sqil", "--encoder", "oracle", "--demos", "x.h5"], "not found: "),
    (["--algo", "bc", "--encoder", "oracle"], "accepted: sac, sqil"),
])
def test_cli_refuses_before_a_run_starts(tmp_path, monkeypatch, args, message):
    result = invoke(tmp_path, monkeypatch, *args)
    assert isinstance(result.exception, BadInput) and message in str(result.exception), result.output
    assert Store(f"sqlite:///{tmp_path}/runs.db").list_runs() == []


def test_cli_runs_sqil_on_named_demos(demo_store, tmp_path, monkeypatch):
    import json

    _, _, path = demo_store
    result = invoke(tmp_path, monkeypatch, "--algo", "sqil", "--demos", path, "--encoder", "oracle", "--task", "run",
                    "--steps", "200", "--distractors", "none", "--set", "sac.initial_steps=100",
                    "--set", "eval_every=200", "--set", "eval_episodes=1", "--set", "sac.batch_size=16",
                    "--set", "sqil.demo_fraction=0.25", "--json")
    assert result.exit_code == 0, (result.output, result.exception)
    (run,) = json.loads(result.stdout[result.stdout.index("["):])
    store = Store(f"sqlite:///{tmp_path}/runs.db")
    record = store.get_run(run["run_id"])
    assert record.config["algo"] == "sqil" and record.config["sqil.demo_fraction"] == 0.25
    assert [d.path for d in store.run_datasets(record.id)] == [os.path.abspath(path)]
