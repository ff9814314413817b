"""Plugin discovery: one pluggy PluginManager fed by the ``shiftbench`` entry-point group.

Built-in shifters, cases and solvers are registered through the same group as
third-party packages, so listing and lookup treat them alike.
"""
from __future__ import annotations

from dataclasses import dataclass

import pluggy

from shiftbench import hookspecs
from shiftbench.api import Case, Component, ParameterError, Shifter, Solver

GROUP = "shiftbench"
KINDS = {"shifters": Shifter, "cases": Case, "solvers": Solver}


@dataclass(frozen=True)
class Entry:
    """One registered plugin class and where it came from."""

    kind: str
    name: str
    cls: type
    origin: str


class UnknownPlugin(ParameterError):
    """A name that is not registered; the message lists the known names."""


class Registry:
    def __init__(self, pm: pluggy.PluginManager) -> None:
        self.pm = pm
        origins = {id(plugin): f"{dist.project_name} {dist.version}"
                   for plugin, dist in pm.list_plugin_distinfo()}
        self.entries: dict[str, dict[str, Entry]] = {}
        for kind, base in KINDS.items():
            hook = getattr(pm.hook, f"shiftbench_register_{kind}")
            table: dict[str, Entry] = {}
            for impl in hook.get_hookimpls():
                origin = origins.get(id(impl.plugin), impl.plugin_name)
                if origin.startswith("shiftbench "):
                    origin = "built-in"
                for cls in impl.function() or []:
                    if not (isinstance(cls, type) and issubclass(cls, base) and cls.name):
                        raise TypeError(f"{impl.plugin_name}: {cls!r} is not a named {base.__name__}")
                    if cls.name in table:
                        raise TypeError(f"{kind[:-1]} '{cls.name}' registered twice "
                                        f"({table[cls.name].origin} and {origin})")
                    table[cls.name] = Entry(kind, cls.name, cls, origin)
            self.entries[kind] = dict(sorted(table.items()))

    def names(self, kind: str) -> list[str]:
        return list(self.entries[kind])

    def get(self, kind: str, name: str) -> type[Component]:
        try:
            return self.entries[kind][name].cls
        except KeyError:
            known = ", ".join(self.names(kind)) or "none"
            raise UnknownPlugin(f"unknown {kind[:-1]} '{name}' (known: {known})") from None


def load() -> Registry:
    """A registry of everything installed in the ``shiftbench`` entry-point group."""
    pm = pluggy.PluginManager(GROUP)
    pm.add_hookspecs(hookspecs)
    pm.load_setuptools_entrypoints(GROUP)
    pm.check_pending()
    return Registry(pm)
