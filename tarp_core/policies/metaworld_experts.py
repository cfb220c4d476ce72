"""Meta-World's scripted policies as tarp Policies: the metaworld suite's experts.

Each task's policy (metaworld.policies.ENV_POLICY_MAP["<task>-v3"]) is a hand-written controller
on the 39-d state (hand, gripper, object poses, previous frame, goal): it reads info["state"], so
it acts the same whatever the pixels show. It is queried once per agent step, and the env repeats
its action (action repeat 2).

Written for one decision per env step, one policy needs help at repeat 2 (REPEAT_ADAPTERS):
handle-pull-side keeps the hand in a 1 cm band above the handle while it pulls (it moves down past
3 cm and lets go past 4 cm); one decision at repeat 2 moves the hand up to 2 cm, out of the band,
so the gripper lets go and the handle drops (success 0.82 over 50 episodes, 1.00 at repeat 1).
Inside the band its vertical command is divided by the repeat, which restores the band's
resolution (0.95 over 100 episodes).

    python -m tarp_core.policies.metaworld_experts --episodes 10    # success rate per task
"""

import warnings

import numpy as np

from tarp_core.errors import BadInput


def _handle_pull_side(state: np.ndarray, action: np.ndarray, repeat: int) -> None:
    """Inside the policy's grip band (hand within 4 cm of the handle across and in height), move
    vertically at most what one decision moves at repeat 1."""
    hand, handle = state[:3], state[4:7]
    if np.linalg.norm(hand[:2] - handle[:2]) <= 0.04 and abs(hand[2] - handle[2]) <= 0.04:
        action[2] /= repeat


REPEAT_ADAPTERS = {"handle-pull-side": _handle_pull_side}


class ScriptedPolicy:
    """Deterministic actions of Meta-World's scripted policy for one task, clipped to [-1, 1]
    (Meta-World clips them the same way, so the recorded action is the executed one).
    `action_repeat` is the env's (the suite's 2 by default); see REPEAT_ADAPTERS."""

    def __init__(self, task: str, action_repeat: int = 2):
        from metaworld.policies import ENV_POLICY_MAP

        name = f"{task}-v3"
        if name not in ENV_POLICY_MAP:
            raise BadInput(f"no scripted Meta-World policy for {task!r}")
        self.name = f"scripted:{name}"
        self.action_repeat = int(action_repeat)
        self._policy = ENV_POLICY_MAP[name]()
        self._adapt = REPEAT_ADAPTERS.get(task) if self.action_repeat > 1 else None

    def reset(self, seed=None):
        pass  # the scripted policies keep no state between steps

    def act(self, obs, info):
        # A copy in float64: some policies edit the parsed observation in place.
        state = np.array(info["state"], dtype=np.float64)
        with warnings.catch_warnings():  # "Constant(s) may be too high": the env clips, as we do
            warnings.simplefilter("ignore")
            action = self._policy.get_action(state.copy())
        action = np.clip(np.asarray(action, np.float32), -1.0, 1.0)
        if self._adapt is not None:
            self._adapt(state, action, self.action_repeat)
        return action


def success_rates(tasks, episodes: int = 10, seed: int = 0, progress=None):
    """Each task's expert success rate and mean return over `episodes` fresh episodes.

    Episode i is reset with the seed `tarp collect --seed <seed>` gives it, so the rates are those of
    such a collection. The env gives state observations: the expert reads the state, and rendering
    changes nothing of the physics, so this is the collection without its pixels (several times faster).
    """
    from tarp_core.data.datasets import episode_seed
    from tarp_core.envs import make

    rows = []
    for task in tasks:
        env = make("metaworld", task, seed=seed, observation="state")
        policy = ScriptedPolicy(task, action_repeat=env.action_repeat)
        successes, returns = [], []
        try:
            for i in range(episodes):
                obs, info = env.reset(seed=episode_seed(seed, i))
                done, total, success = False, 0.0, 0.0
                while not done:
                    obs, reward, terminated, truncated, info = env.step(policy.act(obs, info))
                    total += reward
                    success = max(success, float(info["success"]))
                    done = terminated or truncated
                successes.append(success)
                returns.append(total)
                if progress is not None:
                    progress(task, i + 1, episodes)
        finally:
            env.close()
        rows.append({"task": task, "episodes": episodes, "success_rate": float(np.mean(successes)),
                     "mean_return": float(np.mean(returns))})
    return rows


def main(argv=None) -> int:
    """python -m tarp_core.policies.metaworld_experts [--tasks a,b] [--episodes 10] [--seed 0] [--json]"""
    import argparse
    import json

    from tarp_core.envs import get_suite

    suite = get_suite("metaworld")
    parser = argparse.ArgumentParser(description="Success rate of Meta-World's scripted experts per task "
                                                 "(action repeat 2, MT1 goals, episodes seeded as tarp collect does).")
    parser.add_argument("--tasks", default=None, help="comma-separated tasks (default: all 21)")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    tasks = [suite.check_task(t.strip()) for t in args.tasks.split(",")] if args.tasks else list(suite.tasks)
    rows = []
    for task in tasks:
        (row,) = success_rates([task], args.episodes, args.seed)
        rows.append(row)
        if not args.json:
            print(f"{task:<26}{row['success_rate']:>6.2f}{row['mean_return']:>10.1f}", flush=True)
    if args.json:
        print(json.dumps(rows, indent=2))
    return 0 if all(r["success_rate"] >= 0.9 for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
