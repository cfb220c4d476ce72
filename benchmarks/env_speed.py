"""Distracting env speed: agent steps/s against baselines measured in the same run.

dmc: three ways to produce one 64x64 pixel observation per agent step of the walker (walk task,
action repeat 2, random actions, resets included):

  dm_control default   physics.render(64, 64, camera_id=0) with the model's default visual options
                       (shadow map, 4x multisampling): what you get from dm_control out of the box
  fast, no distractor  tarp's WalkerEnv with distractors="none" (fast render, 3 stacked frames)
  distracting          tarp's WalkerEnv with distractors="images" (fast render + colour key + video)
  distracting, hard    tarp's WalkerEnv with distractors="images@hard": Distracting Control's hard level,
                       the video plus the camera moving every control step and the colours shifted
                       per episode (model rgba edited once per episode, camera pose written per step)

metaworld: the same three for Meta-World's push task (corner camera, action repeat 2, 250 agent
steps per episode, goals reset from MT1's training set):

  metaworld default        Meta-World's own env.render() (gymnasium's MuJoCo renderer, 64x64,
                           the model's default visual options)
  metaworld fast           tarp's MetaWorldEnv with distractors="none"
  metaworld distracting    tarp's MetaWorldEnv with distractors="images" (floor and sky keyed)

The configurations run interleaved in rounds so background load hits them alike. Targets:
dmc distracting / dm_control default >= 5x, distracting / fast no distractor >= 0.8x, and the same
0.8x for distracting at hard;
metaworld distracting >= 100 agent steps/s in one process, reported both by the wall clock and per CPU
second of the env's process (the rate it reaches with a core to itself, whatever else runs).
Each configuration lives in its own process (see Worker). `--workers N` also runs N distracting
envs of each suite in N processes at once (LP_NUM_THREADS=0, one core each).

    python benchmarks/env_speed.py                    # about a minute on 2 cores
    python benchmarks/env_speed.py --suite metaworld --steps 500 --rounds 5
    python benchmarks/env_speed.py --steps 200 --rounds 4 --workers 2
"""

import argparse
import json
import multiprocessing as mp
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

import numpy as np  # noqa: E402

TASK = "walk"
IMAGE_SIZE = 64
ACTION_REPEAT = 2
FRAME_STACK = 3


class DmControlDefault:
    """dm_control's own render of the same walker, default visual options, one per agent step."""

    def __init__(self, seed=0):
        from tarp_core.envs.dmc import load_dm_env

        self.env = load_dm_env(TASK, seed)
        self.action_dim = self.env.action_spec().shape[0]
        self.env.reset()

    def step(self, action):
        for _ in range(ACTION_REPEAT):
            time_step = self.env.step(action)
        self.env.physics.render(IMAGE_SIZE, IMAGE_SIZE, camera_id=0)
        if time_step.last():
            self.env.reset()

    def close(self):
        self.env.close()


class Tarp:
    def __init__(self, distractors, seed=0):
        from tarp_core.envs.dmc import make_env

        self.env = make_env(TASK, seed=seed, image_size=IMAGE_SIZE, frame_stack=FRAME_STACK,
                            action_repeat=ACTION_REPEAT, distractors=distractors)
        self.action_dim = self.env.action_space.shape[0]
        self.env.reset(seed=seed)

    def step(self, action):
        _, _, terminated, truncated, _ = self.env.step(action)
        if terminated or truncated:
            self.env.reset()

    def close(self):
        self.env.close()


MW_TASK = "push"


class MetaWorldDefault:
    """Meta-World's own render of the same task: gymnasium's MuJoCo renderer, default visual options."""

    def __init__(self, seed=0):
        from metaworld.env_dict import ALL_V3_ENVIRONMENTS

        from tarp_core.envs.metaworld import mt1_tasks, v3_name

        self.tasks = mt1_tasks(MW_TASK)
        self.env = ALL_V3_ENVIRONMENTS[v3_name(MW_TASK)](render_mode="rgb_array", camera_name="corner",
                                                         width=IMAGE_SIZE, height=IMAGE_SIZE)
        self.rng = np.random.default_rng(seed)
        self.action_dim = 4
        self._reset()

    def _reset(self):
        self.env.set_task(self.tasks[int(self.rng.integers(len(self.tasks)))])
        self.env.reset()

    def step(self, action):
        for _ in range(ACTION_REPEAT):
            self.env.step(action)
            if self.env.curr_path_length >= self.env.max_path_length:
                break
        self.env.render()
        if self.env.curr_path_length >= self.env.max_path_length:
            self._reset()

    def close(self):
        self.env.close()


class TarpMetaWorld(Tarp):
    def __init__(self, distractors, seed=0):
        from tarp_core.envs.metaworld import make_env

        self.env = make_env(MW_TASK, seed=seed, image_size=IMAGE_SIZE, frame_stack=FRAME_STACK,
                            action_repeat=ACTION_REPEAT, distractors=distractors)
        self.action_dim = self.env.action_space.shape[0]
        self.env.reset(seed=seed)


CONFIGS = {
    "dm_control default": lambda seed: DmControlDefault(seed),
    "fast, no distractor": lambda seed: Tarp("none", seed),
    "distracting (images)": lambda seed: Tarp("images", seed),
    "distracting, hard": lambda seed: Tarp("images@hard", seed),
    "metaworld default": lambda seed: MetaWorldDefault(seed),
    "metaworld fast": lambda seed: TarpMetaWorld("none", seed),
    "metaworld distracting": lambda seed: TarpMetaWorld("images", seed),
}
SUITES = {
    "dmc": ("dm_control default", "fast, no distractor", "distracting (images)", "distracting, hard"),
    "metaworld": ("metaworld default", "metaworld fast", "metaworld distracting"),
}
DISTRACTING = {"dmc": "distracting (images)", "metaworld": "metaworld distracting"}
METAWORLD_TARGET_STEPS_PER_S = 100.0

# The slow baselines run a fraction of the steps: their rates are as well measured and the run stays short.
SHARE = {"dm_control default": 0.25, "metaworld default": 0.1}


def _run(sim, steps, rng):
    """(wall seconds, CPU seconds of this process, all its threads) for `steps` agent steps."""
    actions = rng.uniform(-1, 1, (steps, sim.action_dim))
    start, cpu = time.perf_counter(), time.process_time()
    for a in actions:
        sim.step(a)
    return time.perf_counter() - start, time.process_time() - cpu


def _serve(name, seed, conn):
    """A worker process owning one configuration: runs `steps` when asked, replies with seconds."""
    sim = CONFIGS[name](seed)
    rng = np.random.default_rng(seed)
    _run(sim, 10, rng)  # warm-up: render context, shader compilation, the video cache
    conn.send("ready")
    while (steps := conn.recv()) is not None:
        conn.send(_run(sim, steps, rng))
    sim.close()


class Worker:
    # Each configuration runs in its own process: a tarp renderer (offsamples 0) in the same
    # process makes dm_control's physics.render return garbage frames, and faster than real ones.
    def __init__(self, ctx, name, seed=0):
        self.conn, child = ctx.Pipe()
        self.process = ctx.Process(target=_serve, args=(name, seed, child), daemon=True)
        self.process.start()

    def wait_ready(self):
        assert self.conn.recv() == "ready"

    def start(self, steps):
        self.conn.send(steps)

    def result(self):
        return self.conn.recv()

    def stop(self):
        self.conn.send(None)
        self.process.join(timeout=30)


def measure(rounds, per_round, names):
    """Per-round agent steps/s of each named configuration, the configurations taking turns (one process
    runs at a time), so a burst of background load lands in one round rather than one configuration."""
    ctx = mp.get_context("spawn")
    workers = {name: Worker(ctx, name) for name in names}
    for w in workers.values():
        w.wait_ready()
    steps = {name: max(1, round(per_round * SHARE.get(name, 1.0))) for name in workers}
    rates = {name: [] for name in workers}
    cpu_rates = {name: [] for name in workers}
    for _ in range(rounds):
        for name, w in workers.items():
            w.start(steps[name])
            wall, cpu = w.result()
            rates[name].append(steps[name] / wall)
            cpu_rates[name].append(steps[name] / max(cpu, 1e-9))
    for w in workers.values():
        w.stop()
    return {name: steps[name] * rounds for name in workers}, rates, cpu_rates


def measure_parallel(processes, steps, name="distracting (images)"):
    """Aggregate agent steps/s of `processes` envs of configuration `name` stepping at once, one per process."""
    ctx = mp.get_context("spawn")
    os.environ["LP_NUM_THREADS"] = "0"  # inherited by the children: llvmpipe renders on the calling core
    try:
        workers = [Worker(ctx, name, seed=i) for i in range(processes)]
    finally:
        del os.environ["LP_NUM_THREADS"]
    for w in workers:
        w.wait_ready()
    for w in workers:
        w.start(steps)
    rate = sum(steps / w.result()[0] for w in workers)
    for w in workers:
        w.stop()
    return rate


def _dmc_report(args, steps, rates, cpu_rates):
    rate = {name: float(np.median(r)) for name, r in rates.items()}
    mine = np.array(rates["distracting (images)"])
    # Ratios pair the configurations round by round; the median ignores a round hit by a load burst.
    ratio = {name: float(np.median(mine / np.array(r))) for name, r in rates.items()}
    result = {
        "task": TASK, "image_size": IMAGE_SIZE, "frame_stack": FRAME_STACK, "action_repeat": ACTION_REPEAT,
        "rounds": args.rounds, "agent_steps": steps,
        "steps_per_s": {name: round(r, 1) for name, r in rate.items()},
        "ratio_to_dm_control_default": round(ratio["dm_control default"], 2),
        "ratio_to_fast_no_distractor": round(ratio["fast, no distractor"], 3),
        "hard_ratio_to_fast_no_distractor": round(float(np.median(
            np.array(rates["distracting, hard"]) / np.array(rates["fast, no distractor"]))), 3),
        "targets": {"ratio_to_dm_control_default": 5.0, "ratio_to_fast_no_distractor": 0.8,
                    "hard_ratio_to_fast_no_distractor": 0.8},
    }
    _add_parallel(result, args, steps, rate, "distracting (images)")

    print(f"walker {TASK}, {IMAGE_SIZE}x{IMAGE_SIZE}, {FRAME_STACK} stacked frames, action repeat {ACTION_REPEAT}; "
          f"{args.rounds} interleaved rounds, one process per configuration; medians over rounds")
    print(f"{'configuration':<24}{'agent steps':>12}{'steps/s':>10}{'distracting is':>17}")
    for name, r in rate.items():
        print(f"{name:<24}{steps[name]:>12}{r:>10.1f}{ratio[name]:>16.2f}x")
    _print_parallel(args, result)
    ok_default = result["ratio_to_dm_control_default"] >= 5.0
    ok_fast = result["ratio_to_fast_no_distractor"] >= 0.8
    ok_hard = result["hard_ratio_to_fast_no_distractor"] >= 0.8
    print(f"target >= 5x dm_control default: {'met' if ok_default else 'MISSED'}; "
          f"target >= 0.8x fast render: {'met' if ok_fast else 'MISSED'}; "
          f"hard >= 0.8x fast render: {result['hard_ratio_to_fast_no_distractor']:.2f}x, "
          f"{'met' if ok_hard else 'MISSED'}")
    return result


def _add_parallel(result, args, steps, rate, name):
    """With --workers N > 1: measure N processes of configuration `name` at once; record rate and speedup."""
    if args.workers <= 1:
        return
    parallel = measure_parallel(args.workers, steps[name] // args.rounds * 2, name)
    result["workers"] = args.workers
    result["parallel_steps_per_s"] = round(parallel, 1)
    result["parallel_speedup"] = round(parallel / rate[name], 2)


def _print_parallel(args, result):
    if "parallel_steps_per_s" in result:
        print(f"{'distracting, ' + str(args.workers) + ' procs':<24}{'':>12}{result['parallel_steps_per_s']:>10.1f}"
              f"   ({result['parallel_speedup']}x one process, all together)")


def _metaworld_report(args, steps, rates, cpu_rates):
    rate = {name: float(np.median(r)) for name, r in rates.items()}
    cpu_rate = {name: float(np.median(r)) for name, r in cpu_rates.items()}
    mine = np.array(rates["metaworld distracting"])
    ratio = {name: float(np.median(mine / np.array(r))) for name, r in rates.items()}
    result = {
        "task": MW_TASK, "image_size": IMAGE_SIZE, "frame_stack": FRAME_STACK, "action_repeat": ACTION_REPEAT,
        "rounds": args.rounds, "agent_steps": steps,
        "steps_per_s": {name: round(r, 1) for name, r in rate.items()},
        "steps_per_cpu_s": {name: round(r, 1) for name, r in cpu_rate.items()},
        "ratio_to_metaworld_default": round(ratio["metaworld default"], 2),
        "ratio_to_fast_no_distractor": round(ratio["metaworld fast"], 3),
        "targets": {"distracting_steps_per_s": METAWORLD_TARGET_STEPS_PER_S},
    }
    _add_parallel(result, args, steps, rate, "metaworld distracting")

    print(f"metaworld {MW_TASK}, {IMAGE_SIZE}x{IMAGE_SIZE} corner camera, {FRAME_STACK} stacked frames, action repeat "
          f"{ACTION_REPEAT}; {args.rounds} interleaved rounds, one process per configuration; medians over rounds")
    print(f"{'configuration':<24}{'agent steps':>12}{'steps/s':>10}{'steps/CPU-s':>13}{'distracting is':>17}")
    for name, r in rate.items():
        print(f"{name:<24}{steps[name]:>12}{r:>10.1f}{cpu_rate[name]:>13.1f}{ratio[name]:>16.2f}x")
    _print_parallel(args, result)
    # steps/CPU-s is the rate with a core to itself: on a machine shared with other jobs (or under
    # nice) the wall-clock rate says more about the others than about the env.
    ok = rate["metaworld distracting"] >= METAWORLD_TARGET_STEPS_PER_S
    ok_cpu = cpu_rate["metaworld distracting"] >= METAWORLD_TARGET_STEPS_PER_S
    print(f"target >= {METAWORLD_TARGET_STEPS_PER_S:.0f} agent steps/s with distractors in one process: "
          f"wall clock {'met' if ok else 'MISSED'}, per CPU second {'met' if ok_cpu else 'MISSED'}")
    return result


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--suite", choices=("all",) + tuple(SUITES), default="all",
                        help="which suite's configurations to run (default all)")
    parser.add_argument("--steps", type=int, default=1000,
                        help="agent steps per fast configuration, split over the rounds; the slow default-render "
                             "baselines run a fraction of them (default 1000)")
    parser.add_argument("--rounds", type=int, default=10, help="interleaved rounds (default 10)")
    parser.add_argument("--workers", type=int, default=1,
                        help="also measure this many distracting envs in parallel processes (default 1: skip)")
    args = parser.parse_args(argv)
    if args.steps < args.rounds or args.rounds < 1:
        parser.error("--steps must be at least --rounds, and --rounds at least 1")

    suites = tuple(SUITES) if args.suite == "all" else (args.suite,)
    names = [name for suite in suites for name in SUITES[suite]]
    steps, rates, cpu_rates = measure(args.rounds, args.steps // args.rounds, names)
    result = {"benchmark": "env_speed"}
    reports = {"dmc": _dmc_report, "metaworld": _metaworld_report}
    for i, suite in enumerate(suites):
        if i:
            print()
        part = reports[suite](args, {n: steps[n] for n in SUITES[suite]}, {n: rates[n] for n in SUITES[suite]},
                              {n: cpu_rates[n] for n in SUITES[suite]})
        if suite == "dmc":
            result.update(part)  # the walker's figures stay at the top level, as before
        else:
            result[suite] = part
    result["load_average_1min"] = round(os.getloadavg()[0], 2)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
