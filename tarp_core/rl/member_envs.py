"""What a lockstep learner asks of its members' envs, and the evaluation loop over them.

The learner (tarp_core.rl.offpolicy) takes the envs already built: an object with one training and
one evaluation env per member (MemberEnvs of envs/members.py, built by the run layer) offering

    spaces()                                   (observation space, action space)
    reset({member: seed}, which)               {member: (obs, info)}
    step_async({member: action}, which); step_wait()
    step({member: action}, which)              {member: (obs, reward, terminated, truncated, info)}

with `which` TRAIN or EVAL (tarp_core.env_roles). Nothing here imports env code.
"""

from typing import Dict, List

from tarp_core.env_roles import EVAL


def lockstep_episodes(envs, act, members: List[int], episodes: int, seeds: Dict[int, int],
                      which: str = EVAL) -> Dict[int, List[tuple]]:
    """`episodes` episodes of each member's `which` env, all members stepping together.

    Member m's k-th episode starts from reset(seed=seeds[m] + k); `act({m: (obs, info)})` returns
    {m: action} for the members still playing. Returns {m: [(return, succeeded), ...]} (an episode
    succeeded if any of its steps reported info["success"]).
    """
    results: Dict[int, List[tuple]] = {m: [] for m in members}
    current = envs.reset({m: seeds[m] for m in members}, which)
    totals = {m: 0.0 for m in members}
    success = {m: False for m in members}
    while current:
        stepped = envs.step(act(current), which)
        restart = {}
        for m, (obs, reward, terminated, truncated, info) in stepped.items():
            totals[m] += float(reward)
            success[m] = success[m] or bool(info.get("success", False))
            current[m] = (obs, info)
            if terminated or truncated:
                results[m].append((totals[m], success[m]))
                totals[m], success[m] = 0.0, False
                del current[m]
                if len(results[m]) < episodes:
                    restart[m] = seeds[m] + len(results[m])
        current.update(envs.reset(restart, which) if restart else {})
    return results
