"""pluggy hook specifications. Each hook returns a list of classes; pluggy only
advertises plugins, the time loop calls the objects directly."""
import pluggy

hookspec = pluggy.HookspecMarker("shiftbench")


@hookspec
def shiftbench_register_shifters():
    """Return a list of :class:`shiftbench.Shifter` subclasses."""


@hookspec
def shiftbench_register_cases():
    """Return a list of :class:`shiftbench.Case` subclasses."""


@hookspec
def shiftbench_register_solvers():
    """Return a list of :class:`shiftbench.Solver` subclasses."""


@hookspec
def shiftbench_compiled_checks():
    """Return a list of :class:`shiftbench.selfcheck.CompiledCheck`: the plugin's compiled
    families on a few particles against a reference that does not run the cached machine
    code (e.g. ``selfcheck.python_reference``). Run after every cache priming."""
