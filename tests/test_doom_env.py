"""The doom suite: observations, seeding, the reward from the game's measurements, and the scripted experts.

Tests that run the game are skipped when vizdoom is not installed (pip install 'tarp[doom]').
"""

import importlib.util
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tarp_core.envs import get_suite, make
from tarp_core.envs.doom import ACTION, ACTION_NAMES, STATE_FIELDS, STATE_INDEX
from tarp_core.envs.doom_reward import Measurements, doom_reward, task_weights
from tarp_core.errors import BadInput
from tarp_core.policies import get_expert, make_policy
from tarp_core.policies.doom_experts import DoomExpert

needs_vizdoom = pytest.mark.skipif(importlib.util.find_spec("vizdoom") is None,
                                   reason="vizdoom is not installed (pip install 'tarp[doom]')")


def _state(**fields):
    state = np.zeros(len(STATE_FIELDS), np.float32)
    state[STATE_INDEX["health"]], state[STATE_INDEX["ammo"]] = 100, 50
    for name, value in fields.items():
        state[STATE_INDEX[name]] = value
    return {"state": state}


def _rollout(task, seed, steps, policy=None):
    """Measurements before each step and the actions of `steps` steps of the expert (or `policy`)."""
    env = make("doom", task, seed=seed)
    try:
        obs, info = env.reset(seed=seed)
        policy = policy or DoomExpert(task)
        policy.reset(seed)
        measurements, actions, rewards = [info["measurements"]], [], []
        for _ in range(steps):
            actions.append(policy.act(obs, info))
            obs, reward, terminated, truncated, info = env.step(actions[-1])
            measurements.append(info["measurements"])
            rewards.append(reward)
            if terminated or truncated:
                break
        return np.array(measurements), np.array(actions), np.array(rewards)
    finally:
        env.close()


def test_missing_vizdoom_is_one_line_bad_input(monkeypatch):
    monkeypatch.setitem(sys.modules, "vizdoom", None)  # what `import vizdoom` sees when it is not installed
    suite = get_suite("doom")
    assert suite.pretrain_tasks == ("frags", "health", "ammo_health_no_frags") and suite.target_tasks == ("balanced",)
    for use in (lambda: make("doom", "frags"), lambda: get_expert("doom", "frags")):
        with pytest.raises(BadInput, match=r"pip install 'tarp\[doom\]'") as err:
            use()
        assert "\n" not in str(err.value)


def test_expert_aims_shoots_and_flees_by_task():
    hunter, gatherer, healer = DoomExpert("frags"), DoomExpert("ammo_health_no_frags"), DoomExpert("health")
    ahead = _state(enemy_count=1, enemy_forward=400, enemy_left=5)
    to_the_left = _state(enemy_count=1, enemy_forward=300, enemy_left=200)
    close_by = _state(enemy_count=1, enemy_forward=150, enemy_left=2)
    assert ACTION_NAMES[hunter.act(None, ahead)] == "attack"
    assert ACTION_NAMES[hunter.act(None, to_the_left)] == "turn_left"
    assert ACTION_NAMES[gatherer.act(None, ahead)] in ("forward_left", "forward_right")   # turns away, no shot
    assert ACTION_NAMES[healer.act(None, ahead)] in ("forward_left", "forward_right")     # too far to bother
    assert ACTION_NAMES[healer.act(None, close_by)] == "attack"                           # self-defence
    medikit_right = _state(health=40, health_count=1, health_forward=200, health_left=-60)
    assert ACTION_NAMES[healer.act(None, medikit_right)] == "forward_right"
    assert ACTION_NAMES[hunter.act(None, _state(ammo=3, bullets_count=1, bullets_forward=300))] == "forward"
    never_fires = {ACTION["attack"], ACTION["attack_left"], ACTION["attack_right"]}
    assert gatherer.act(None, _state(ammo=0, enemy_count=1, enemy_forward=100)) not in never_fires


@needs_vizdoom
def test_observation_shapes_and_info():
    env = make("doom", "balanced", seed=0, distractors="images")  # accepted; the game's own textures show
    obs, info = env.reset(seed=0)
    assert env.observation_space.shape == obs.shape == (4, 64, 64) and obs.dtype == np.uint8
    assert env.action_space.n == len(ACTION_NAMES) == 11
    assert info["state"].shape == (len(STATE_FIELDS),) and info["state"].dtype == np.float32
    assert info["frame"].shape == (1, 64, 64) and info["background_id"] == 0 and env.distractors == "none"
    assert info["state"][STATE_INDEX["health"]] == 100 and info["state"][STATE_INDEX["ammo"]] == 50
    assert np.array_equal(obs[0], obs[-1])  # a reset repeats the first frame
    for _ in range(5):
        obs, *_ = env.step(ACTION["turn_left"])
    assert not np.array_equal(obs[0], obs[-1]) and 20 < obs.mean() < 200
    env.close()
    state_env = make("doom", "frags", seed=0, observation="state")
    obs, info = state_env.reset(seed=0)
    assert obs.shape == (len(STATE_FIELDS),) and np.array_equal(obs, info["state"])
    state_env.close()
    with pytest.raises(BadInput, match="unknown distractor spec"):
        make("doom", "frags", distractors="videos")


@needs_vizdoom
def test_same_seed_same_episode_other_seed_other_episode():
    def frames(seed):
        env = make("doom", "frags", seed=seed)
        obs, _ = env.reset(seed=seed)
        out = [obs]
        for a in np.random.default_rng(0).integers(0, 11, 120):
            obs, *_ = env.step(int(a))
            out.append(obs)
        env.close()
        return np.stack(out)

    a, b, c = frames(3), frames(3), frames(4)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


@needs_vizdoom
def test_reward_is_the_weighted_change_of_the_measurements():
    for task in ("frags", "ammo_health_no_frags", "balanced"):
        measurements, _, rewards = _rollout(task, seed=1, steps=600)
        expected = [doom_reward(task_weights(task), Measurements(*m0), Measurements(*m1))
                    for m0, m1 in zip(measurements[:-1], measurements[1:])]
        assert np.allclose(rewards, expected)
        assert np.any(rewards != 0)


@needs_vizdoom
def test_hunter_kills_and_gatherer_collects_without_firing():
    measurements, actions, _ = _rollout("frags", seed=1, steps=600)
    fired = np.isin(actions, [ACTION["attack"], ACTION["attack_left"], ACTION["attack_right"]])
    assert fired.sum() > 20 and measurements[-1, 2] >= 1  # it shoots and kills
    measurements, actions, _ = _rollout("ammo_health_no_frags", seed=0, steps=300)
    assert not np.isin(actions, [ACTION["attack"], ACTION["attack_left"], ACTION["attack_right"]]).any()
    assert np.all(np.diff(measurements[:, 0]) >= 0) and measurements[-1, 0] > measurements[0, 0]  # picked up bullets
    assert measurements[-1, 2] == 0
    measurements, _, _ = _rollout("health", seed=2, steps=300)
    assert np.any(np.diff(measurements[:, 1]) > 0)  # picked up a health item


@needs_vizdoom
def test_expert_beats_random_on_the_frags_task():
    env = make("doom", "frags", seed=0)
    random_policy = make_policy("random", "doom", "frags", env, seed=0)
    env.close()
    expert_frags = _rollout("frags", seed=1, steps=600)[0][-1, 2]
    random_frags = _rollout("frags", seed=1, steps=600, policy=random_policy)[0][-1, 2]
    assert expert_frags > random_frags


def _alive(pid: int) -> bool:
    """True while `pid` runs (a zombie, killed but not yet reaped, counts as gone)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _engines_of(pid: int) -> list:
    """Pids of the ViZDoom engines that process `pid` started (its children running the engine)."""
    engines = []
    for entry in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{entry}/stat") as f:
                parent = int(f.read().rsplit(")", 1)[1].split()[1])
            with open(f"/proc/{entry}/cmdline", "rb") as f:
                argv = f.read().split(b"\0")
        except (OSError, IndexError, ValueError):
            continue
        if parent == pid and os.path.basename(argv[0]) == b"vizdoom":
            engines.append(int(entry))
    return engines


def _kill_controller_and_watch_engine(kill_when_engine_appears: bool) -> None:
    """Start a process that makes a doom env, SIGKILL it (as a timeout or a terminated collection worker
    would: no close(), no atexit), and check that its engine ends within the guard's poll."""
    code = "import time; from tarp_core.envs import make; env = make('doom', 'frags'); print('ready', flush=True); time.sleep(600)"
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True,
                            cwd=Path(__file__).resolve().parents[1])
    try:
        deadline = time.monotonic() + 60
        if kill_when_engine_appears:  # the engine has started, game.init() has not returned yet
            while not (engines := _engines_of(proc.pid)) and proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.002)
        else:
            assert proc.stdout.readline().strip() == "ready"
            engines = _engines_of(proc.pid)
        assert len(engines) == 1 and _alive(engines[0])
        proc.kill()
        proc.wait()
        deadline = time.monotonic() + 20
        while _alive(engines[0]) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not _alive(engines[0])
    finally:
        proc.kill()
        proc.wait()


@needs_vizdoom
@pytest.mark.skipif(not os.path.isdir("/proc"), reason="the engine guard reads /proc (Linux)")
def test_engine_does_not_outlive_a_killed_controller():
    _kill_controller_and_watch_engine(kill_when_engine_appears=False)


@needs_vizdoom
@pytest.mark.skipif(not os.path.isdir("/proc"), reason="the engine guard reads /proc (Linux)")
def test_engine_does_not_outlive_a_controller_killed_while_the_game_starts():
    # A collection worker terminated while it builds its env (more workers than episodes) left engines
    # running for good before the guard started ahead of game.init().
    _kill_controller_and_watch_engine(kill_when_engine_appears=True)


# ---- the watchdog: an engine that stops answering is killed, not waited on forever -------------------

@pytest.fixture
def quick_watchdog(monkeypatch):
    from tarp_core.envs import doom_engine

    for name, seconds in (("POLL_S", 0.2), ("CALL_LIMIT_S", 2.0), ("CLOSE_LIMIT_S", 2.0), ("START_LIMIT_S", 3.0)):
        monkeypatch.setattr(doom_engine, name, seconds)
    return doom_engine


def _stop_engine() -> int:
    """SIGSTOP this process's one ViZDoom engine (it then answers nothing, as a hung engine would)."""
    engines = _engines_of(os.getpid())
    assert len(engines) == 1
    os.kill(engines[0], 19)  # SIGSTOP
    return engines[0]


@needs_vizdoom
@pytest.mark.skipif(not os.path.isdir("/proc"), reason="the watchdog reads /proc (Linux)")
def test_a_step_the_engine_never_answers_raises_engine_hung_and_close_returns(quick_watchdog, capfd):
    env = make("doom", "frags")
    env.reset(seed=0)
    env.step(0)
    engine = _stop_engine()
    started = time.monotonic()
    with pytest.raises(quick_watchdog.EngineHung, match="stopped answering make_action for 2 s and was killed"):
        env.step(0)
    assert time.monotonic() - started < 10 and not _alive(engine)
    said = capfd.readouterr().err
    assert "has not answered make_action for 2 s" in said and "most recent call first" in said  # every stack
    started = time.monotonic()
    env.close()
    assert time.monotonic() - started < 10


@needs_vizdoom
@pytest.mark.skipif(not os.path.isdir("/proc"), reason="the watchdog reads /proc (Linux)")
def test_a_close_the_engine_never_finishes_returns_once_the_engine_is_killed(quick_watchdog):
    env = make("doom", "frags")
    env.reset(seed=0)
    engine = _stop_engine()
    started = time.monotonic()
    env.close()  # without the watchdog: joins the engine's thread forever
    assert time.monotonic() - started < 10 and not _alive(engine)
    assert _engines_of(os.getpid()) == []


def _python(code: str):
    """Run `code` in a Python process of its own from the repository root: (the finished process, its seconds)."""
    started = time.monotonic()
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                          cwd=Path(__file__).resolve().parents[1])
    return done, time.monotonic() - started


@needs_vizdoom
@pytest.mark.skipif(not os.path.isdir("/proc"), reason="the watchdog reads /proc (Linux)")
def test_a_start_the_engine_never_finishes_ends_the_process_instead_of_waiting_forever():
    # ViZDoom's controller crashes when its engine dies during init(), so a hung start cannot be retried
    # in-process: the process ends, saying why (a collection or env worker so ended is reported as died).
    code = ("import os, threading, time, sys; sys.path.insert(0, 'tests')\n"
            "from tarp_core.envs import doom_engine, make\n"
            "from test_doom_env import _engines_of\n"
            "doom_engine.POLL_S, doom_engine.START_LIMIT_S = 0.2, 3.0\n"
            "def stop():\n"
            "    while not (engines := _engines_of(os.getpid())): time.sleep(0.002)\n"
            "    os.kill(engines[0], 19)\n"  # SIGSTOP the engine before init() returns
            "threading.Thread(target=stop, daemon=True).start()\n"
            "make('doom', 'frags')\n"
            "print('started', flush=True)\n")
    done, seconds = _python(code)
    assert seconds < 40
    assert done.returncode != 0 and "started" not in done.stdout
    assert "the ViZDoom engine has not answered init for 3 s; killing it" in done.stderr
    assert "most recent call first" in done.stderr  # the stacks, printed before the engine was killed


def _processes_running(command: str) -> bool:
    return command in subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True).stdout


@needs_vizdoom
@pytest.mark.skipif(not os.path.isdir("/proc"), reason="the watchdog reads /proc (Linux)")
def test_a_start_whose_engine_never_comes_up_has_what_it_started_listed_and_killed(tmp_path):
    # The CI of bc14648 waited 600 s in init() beside a running watchdog that found no engine to kill. Here
    # the "engine" ViZDoom launches becomes `sleep` without the engine's token: no engine of this env runs.
    sleeper = f"sleep {os.getpid() % 1000 + 7000}.5"
    fake = tmp_path / "engine.sh"
    fake.write_text(f"#!/bin/sh\nexec env -u TARP_DOOM_GUARD {sleeper}\n")
    fake.chmod(0o755)
    code = ("import vizdoom\n"
            "from tarp_core.envs import doom_engine\n"
            "doom_engine.POLL_S, doom_engine.START_LIMIT_S = 0.2, 3.0\n"
            "def build():\n"
            "    game = vizdoom.DoomGame()\n"
            f"    game.set_vizdoom_path({str(fake)!r})\n"
            "    game.set_window_visible(False)\n"
            "    return game\n"
            "doom_engine.Engine(build).start()\n"
            "print('started', flush=True)\n")
    done, seconds = _python(code)
    assert seconds < 45
    assert done.returncode != 0 and "started" not in done.stdout
    assert "has not answered init for 3 s" in done.stderr and "no engine of this env is running" in done.stderr
    assert sleeper in done.stderr  # listed, then killed (ViZDoom's controller then crashes, as measured)
    assert not _processes_running(sleeper)


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="the watchdog reads /proc (Linux)")
def test_a_start_still_waiting_after_its_engine_is_gone_has_its_process_ended(tmp_path):
    # A controller whose init() goes on waiting once nothing is left to kill: the watchdog ends it (in
    # START_GRACE_S) instead of leaving it waiting forever. The controller here is a stand-in that writes
    # the clock as doom_engine does and waits.
    from tarp_core.envs import doom_watchdog

    clock = tmp_path / "clock"
    code = ("import subprocess, sys, time\n"
            "from tarp_core.envs.doom_watchdog import CALL, CALLS, CLOCK\n"
            f"path = {str(clock)!r}\n"
            "open(path, 'wb').write(bytes(CLOCK.size))\n"
            f"subprocess.Popen([sys.executable, '-I', '-S', {doom_watchdog.__file__!r}, str(__import__('os').getpid()), "
            "'token-of-nothing', path, '0.2', '0'], start_new_session=True)\n"
            "with open(path, 'r+b') as f:\n"
            "    f.write(CALL.pack(time.time(), 2.0, CALLS['init']))\n"
            "time.sleep(60)\n"
            "print('waited', flush=True)\n")
    done, seconds = _python(code)
    assert seconds < 2 + doom_watchdog.START_GRACE_S + 15
    assert done.returncode == -9 and "waited" not in done.stdout
    assert "no engine of this env is running" in done.stderr and "(none)" in done.stderr
    assert "ending process" in done.stderr and "a study resumes it" in done.stderr
