"""Driving suite speed and expert success: agent steps/s per task, against baselines run alike.

Every configuration drives the same expert episodes (seeds 0..E-1; the render never touches the
simulation, so the episodes are identical) at 128x128, 5 Hz agent steps over 15 Hz simulation:

  highway-env viewer   tarp's simulation plus highway-env's own EnvViewer render (rgb_array at
                       128x128, enable_auto_render switched off after each render): the render
                       you get from highway-env, with road and off-road the same grey
  state only           the simulation alone (observation="state"): the floor for any renderer
  tarp, no distractor  tarp's top-down render (cached road map, flat off-road), 3 stacked frames
  tarp, distracting    the same with the `images` distractor video keyed into the off-road area

Rates count env.reset and env.step (with rendering), not the expert's own time, which is printed
separately. Configurations run interleaved, one episode each in turn, so background load hits
them alike. The success table is over the distracting configuration's episodes: an episode
succeeds when the ego reaches the task's goal without a collision (info["success"]).

    python benchmarks/driving_speed.py                       # 3 episodes per task, about a minute
    python benchmarks/driving_speed.py --episodes 20 --configs distracting    # the success table
"""

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

import numpy as np  # noqa: E402

TASKS = ("straight", "right_turn", "left_turn", "curvy_road")
CONFIGS = {  # name -> make_env options
    "viewer": ("highway-env viewer", {"observation": "state"}),
    "state": ("state only", {"observation": "state"}),
    "clean": ("tarp, no distractor", {"distractors": "none"}),
    "distracting": ("tarp, distracting", {"distractors": "images"}),
}


class Runner:
    """One configuration of one task: runs whole expert episodes and keeps their timings."""

    def __init__(self, task, key):
        from tarp_core.envs.driving import make_env
        from tarp_core.policies import get_expert

        self.key = key
        self.env = make_env(task, seed=0, **CONFIGS[key][1])
        self.expert = get_expert("driving", task)
        if key == "viewer":
            self.env.sim.configure({"screen_width": 128, "screen_height": 128, "scaling": 2.0,
                                    "centering_position": [0.5, 0.5]})
            self.env.sim.render_mode = "rgb_array"
        if key == "distracting":  # build the videos before timing (about 0.25 s each, once per process)
            source = self.env._distractor
            for index in range(source.num_videos):
                source.video(index)
        self.env_s = self.expert_s = 0.0
        self.steps = 0
        self.episodes = []

    def _render(self):
        if self.key == "viewer":
            frame = self.env.sim.render()
            self.env.sim.enable_auto_render = False
            assert frame.shape == (128, 128, 3)

    def episode(self, seed):
        t = time.perf_counter()
        obs, info = self.env.reset(seed=seed)
        self._render()
        self.env_s += time.perf_counter() - t
        self.expert.reset(seed)
        ret, steps = 0.0, 0
        while True:
            t = time.perf_counter()
            action = self.expert.act(obs, info)
            t2 = time.perf_counter()
            obs, reward, terminated, truncated, info = self.env.step(action)
            self._render()
            self.env_s += time.perf_counter() - t2
            self.expert_s += t2 - t
            ret += reward
            steps += 1
            if terminated or truncated:
                break
        self.steps += steps
        self.episodes.append({"seed": seed, "success": info["success"], "return": ret, "steps": steps,
                              "density": self.env.density, "crashed": bool(self.env.sim.vehicle.crashed)})

    def close(self):
        self.env.close()


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=3, help="expert episodes per task and configuration")
    parser.add_argument("--tasks", default=",".join(TASKS))
    parser.add_argument("--configs", default=",".join(CONFIGS), help=f"subset of {', '.join(CONFIGS)}")
    parser.add_argument("--json", action="store_true", help="print the results as JSON")
    args = parser.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    tasks, keys = args.tasks.split(","), args.configs.split(",")
    results = {}
    for task in tasks:
        runners = [Runner(task, key) for key in keys]
        for seed in range(args.episodes):
            for runner in runners:
                runner.episode(seed)
        results[task] = {r.key: {"steps_per_s": r.steps / r.env_s, "steps": r.steps,
                                 "expert_ms_per_step": 1000 * r.expert_s / r.steps, "episodes": r.episodes}
                         for r in runners}
        for r in runners:
            r.close()
        print(f"{task}: done", file=sys.stderr, flush=True)
    if args.json:
        print(json.dumps(results, indent=1))
        return results

    print(f"agent steps/s at 128x128 ({args.episodes} expert episodes per task, resets included)")
    print(f"{'task':<12}" + "".join(f"{CONFIGS[k][0]:>22}" for k in keys)
          + ("   distracting / viewer" if {"viewer", "distracting"} <= set(keys) else ""))
    for task, by_key in results.items():
        row = f"{task:<12}" + "".join(f"{by_key[k]['steps_per_s']:>22.1f}" for k in keys)
        if {"viewer", "distracting"} <= set(keys):
            row += f"{by_key['distracting']['steps_per_s'] / by_key['viewer']['steps_per_s']:>23.2f}x"
        print(row)
    key = "distracting" if "distracting" in keys else keys[0]
    print(f"\nexpert over the '{CONFIGS[key][0]}' episodes")
    print(f"{'task':<12}{'episodes':>9}{'success':>9}{'return':>9}{'steps':>7}{'crashes':>8}{'expert ms':>10}"
          "  densities")
    for task, by_key in results.items():
        eps = by_key[key]["episodes"]
        densities = {d: sum(e["density"] == d for e in eps) for d in ("sparse", "medium", "dense")}
        print(f"{task:<12}{len(eps):>9}{np.mean([e['success'] for e in eps]):>9.2f}"
              f"{np.mean([e['return'] for e in eps]):>9.1f}{np.mean([e['steps'] for e in eps]):>7.1f}"
              f"{sum(e['crashed'] for e in eps):>8}{by_key[key]['expert_ms_per_step']:>10.2f}  "
              + " ".join(f"{d} {n}" for d, n in densities.items()))
    return results


if __name__ == "__main__":
    main()
