"""Each suite's experts: `get_expert(suite, task)` is the one way to get the policy that solves a task.

The built-in suites' experts live here, on the policies side (the envs know nothing of policies:
they expose the state layout and constants an expert reads); a plug-in or `gym:` suite keeps its
own `Suite.expert`.

    policy = get_expert("doom", "frags")
    action = policy.act(obs, info)  # experts may read info["state"]
"""

from tarp_core.envs import get_suite
from tarp_core.errors import BadInput


def _dmc(task):
    from tarp_core.policies.expert import load_expert

    return load_expert("dmc", task)


def _metaworld(task):
    from tarp_core.policies.metaworld_experts import ScriptedPolicy

    return ScriptedPolicy(task)


def _driving(task):
    from tarp_core.policies.driving_expert import DrivingExpert

    return DrivingExpert(task)


def _doom(task):
    from tarp_core.envs.doom import require_vizdoom

    require_vizdoom()
    from tarp_core.policies.doom_experts import make_expert

    return make_expert(task)


# suite name -> expert factory(task); each imports its suite's simulator only when it is used
EXPERTS = {"dmc": _dmc, "metaworld": _metaworld, "driving": _driving, "doom": _doom}


def get_expert(suite: str, task: str):
    """The expert policy of `task` of `suite` (BadInput for an unknown suite or a suite without experts)."""
    spec = get_suite(suite)
    factory = EXPERTS.get(spec.name)
    if factory is not None:
        return factory(task)
    if spec.expert is None:
        raise BadInput(f"suite {spec.name!r} has no expert; collect with --policy random or checkpoint:<path>")
    return spec.expert(task)
