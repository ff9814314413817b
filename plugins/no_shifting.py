"""No-Shifting: the base Shifter's no-op behaviour, the denominator of Table II."""
from shiftbench import Shifter, hookimpl


class NoShifting(Shifter):
    """Particles are never shifted (the Shifter defaults)."""

    name = "no_shifting"
    description = "no particle shifting (reference for relative CPU time)"
    supports = ("periodic", "walls")  # nothing to get wrong


@hookimpl
def shiftbench_register_shifters():
    return [NoShifting]
