"""The suite registry: `make(suite, task, ...)` is the one way to build an environment.

Registered suites are looked up by name, and families of suites by a prefix of it (`gym:<id>`, any
registered gymnasium env that renders rgb_array, tarp_core.envs.gym_suite, registered by tarp_core.envs
like the built-in suites). The contract a suite implements is tarp_core.envs.suite. An installed plug-in adds a suite
with an entry point in the group `tarp.suites` naming a Suite or a callable returning one
(tarp_core.plugins); its module is imported when the suite is first used.
"""

from typing import Callable, Dict, Mapping, MutableMapping, Tuple

from tarp_core.envs.suite import Suite
from tarp_core.errors import BadInput, unknown
from tarp_core.plugins import SUITES_GROUP, PluginError, PluginRegistry

# `--set env.<key>=<value>`: the observation settings of `make` a command line may change.
ENV_OPTIONS = {"env.image_size": "image_size", "env.frame_stack": "frame_stack", "env.action_repeat": "action_repeat"}


def _plugin_suite(name: str, obj, origin: str) -> Callable[[], Suite]:
    """A plug-in's entry (a Suite, or a callable returning one) as a factory checking what it returns."""
    def factory() -> Suite:
        suite = obj() if callable(obj) and not isinstance(obj, Suite) else obj
        if not isinstance(suite, Suite):
            raise PluginError(f"{origin} gives {type(suite).__name__}, not a tarp_core.envs.Suite")
        if suite.name != name:
            raise PluginError(f"{origin}: the suite's name is {suite.name!r}; it must be the entry point's, {name!r}")
        return suite

    return factory


_SUITES: MutableMapping[str, Callable[[], Suite]] = PluginRegistry(SUITES_GROUP, _plugin_suite)


_FAMILIES: Dict[str, Callable[[str], Suite]] = {}  # prefix -> factory of the suite of the rest of the name


def register(name: str, factory: Callable[[], Suite]) -> None:
    """Register a suite factory; the suite module is imported only when the suite is used."""
    _SUITES[name] = factory


def register_family(prefix: str, factory: Callable[[str], Suite], placeholder: str) -> None:
    """Register suites named `<prefix><rest>` (gym:<id>): factory(rest) builds the suite of that name;
    `placeholder` names the rest in messages ("<gymnasium id>")."""
    _FAMILIES[prefix] = (factory, placeholder)


def suite_names():
    return tuple(_SUITES)


def get_suite(name: str) -> Suite:
    for prefix, (factory, _) in _FAMILIES.items():
        if isinstance(name, str) and name.startswith(prefix) and name[len(prefix):]:
            return factory(name[len(prefix):])
    if name not in _SUITES:
        raise unknown("env", name, suite_names() + tuple(p + shown for p, (_, shown) in _FAMILIES.items()))
    return _SUITES[name]()


def env_options(overrides: Mapping) -> Tuple[dict, dict]:
    """Split `--set` values into ({make option: int} from the ENV_OPTIONS keys, the other values).

    An env.* key that is not one of them, or a value that is not a positive integer, is a BadInput.
    """
    options, rest = {}, {}
    for key, value in overrides.items():
        if not key.startswith("env."):
            rest[key] = value
            continue
        if key not in ENV_OPTIONS:
            raise unknown("env setting", key, tuple(ENV_OPTIONS))
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise BadInput(f"{key} expects a positive integer, got {value!r}")
        if ENV_OPTIONS[key] == "image_size":  # data no encoder can take is refused before it is collected
            from tarp_core.nets.encoder import conv_channels

            try:
                conv_channels(value)
            except ValueError as err:
                raise BadInput(f"{key}={value}: the encoder's {err}") from None
        options[ENV_OPTIONS[key]] = value
    return options, rest


def make(suite: str, task: str, seed: int = 0, **options):
    """Build the gymnasium Env for `task` of `suite` (see Suite.make_env for the options)."""
    s = get_suite(suite)
    s.check_task(task)
    return s.make_env(task, seed=seed, **options)
