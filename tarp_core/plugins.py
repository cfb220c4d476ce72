"""Plug-ins: installed packages that add pretraining methods or suites through entry points.

A distribution declares, in its pyproject.toml,

    [project.entry-points."tarp.objectives"]
    my-method = "my_pkg.objective:MyObjective"     # an Objective subclass whose `name` is "my-method"
    [project.entry-points."tarp.suites"]
    my-suite = "my_pkg.suite:make_suite"           # a Suite, or a callable returning one

`PluginRegistry` is the mapping both registries (tarp_core.objectives.OBJECTIVES and the suites of
tarp_core.envs.registry) keep their entries in: the built-ins, plus the plug-ins' names read once
from the installed distributions' metadata on first use; a plug-in's module is imported only when
its entry is looked up. A plug-in that fails to import, loads the wrong kind of object or declares
a name that is already taken is a PluginError, one line naming the distribution and the entry
point. It is not a BadInput (exit 2: a value on the command line) but a failure of the installed
environment (exit 1): the user fixes it by repairing or uninstalling the package, not by changing
the command.
"""

from collections.abc import MutableMapping
from importlib import metadata
from typing import Callable, Dict, Iterator

from tarp_core.errors import TarpError

OBJECTIVES_GROUP = "tarp.objectives"
SUITES_GROUP = "tarp.suites"


class PluginError(TarpError):
    """An installed plug-in cannot be used (import failure, wrong object, name clash)."""


def _origin(ep: metadata.EntryPoint) -> str:
    dist = getattr(ep, "dist", None)
    name = f"plug-in {dist.metadata['Name']}" if dist is not None and dist.metadata["Name"] else "a plug-in"
    return f"{name} (entry point {ep.group}: {ep.name} = {ep.value})"


def discover(group: str, taken) -> Dict[str, metadata.EntryPoint]:
    """The entry points of `group` by name; PluginError when one declares a name in `taken` or two
    distributions declare the same name (one distribution found twice on the path counts once)."""
    found: Dict[str, metadata.EntryPoint] = {}
    for ep in metadata.entry_points(group=group):
        if ep.name in taken:
            raise PluginError(f"{_origin(ep)} declares {ep.name!r}, which is a built-in; rename it in the "
                              f"plug-in's entry points")
        if ep.name in found and found[ep.name].value != ep.value:
            raise PluginError(f"{_origin(ep)} declares {ep.name!r}, as does {_origin(found[ep.name])}; "
                              f"uninstall one of them")
        found.setdefault(ep.name, ep)
    return found


def load(ep: metadata.EntryPoint):
    """The object an entry point names; PluginError (one line) when its module fails to import."""
    try:
        return ep.load()
    except Exception as err:  # noqa: BLE001 - any failure of foreign code is reported the same way
        message = str(err).splitlines()[0] if str(err) else ""
        raise PluginError(f"{_origin(ep)} failed to load: {type(err).__name__}: {message}") from err


class PluginRegistry(MutableMapping):
    """Built-in entries plus the plug-ins of one entry-point group, discovered once, loaded lazily.

    `accept(name, obj, origin)` turns a loaded plug-in object into the registry's value, raising
    PluginError (with `origin` in its message) when the object is not what the group expects.
    """

    def __init__(self, group: str, accept: Callable[[str, object, str], object]):
        self.group, self._accept = group, accept
        self._entries: Dict[str, object] = {}
        self._pending = None   # name -> EntryPoint of the plug-ins not loaded yet; None: not discovered

    def _discovered(self) -> Dict[str, metadata.EntryPoint]:
        if self._pending is None:
            self._pending = discover(self.group, self._entries)
        return self._pending

    def __getitem__(self, name):
        pending = self._discovered()  # on the first lookup of any name, so that a clash is always reported
        if name not in self._entries:
            ep = pending.get(name)
            if ep is None:
                raise KeyError(name)
            self._entries[name] = self._accept(name, load(ep), _origin(ep))
            del self._pending[name]
        return self._entries[name]

    def __setitem__(self, name, value):
        self._entries[name] = value
        if self._pending is not None:
            self._pending.pop(name, None)

    def __delitem__(self, name):
        del self._entries[name]

    def __contains__(self, name):
        pending = self._discovered()
        return name in self._entries or name in pending

    def __iter__(self) -> Iterator[str]:
        return iter(list(self._entries) + [n for n in self._discovered() if n not in self._entries])

    def __len__(self):
        return len(list(iter(self)))

    def __repr__(self):
        return f"PluginRegistry({self.group!r}, {list(self)})"
