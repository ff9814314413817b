"""L-NIIPS: localized NIIPS, Algorithm 1 of the NIIPS paper.

Particles with h |grad C_i| > threshold and their neighbours within 2h are flagged
(free-surface and wall particles excluded); the linear system is assembled and solved
on the flagged set only, and the error is re-evaluated only there. Rebuilding the
flagged set after every outer iteration is an option (``rebuild``, off: the paper
flags once per call).

The free surface as the paper writes it (``free_surface=literal``): surface particles are not
shifted, their neighbours are ordinary unknowns. Our treatments (``reference``, ``band``,
``project``; docs/equations.md §6.5, studied in cases/oscillating_droplet/README.md) are
labelled variants, e.g. ``lniips[free_surface=reference]``.
"""
from shiftbench import Parameter, hookimpl
from shiftbench.implicit import ImplicitShifter


class LNIIPS(ImplicitShifter):
    """Localized NIIPS (Algorithm 1)."""

    name = "lniips"
    description = "localized NIIPS (Algorithm 1): solve only on flagged particles and neighbours"
    localized = True
    parameters = {**ImplicitShifter.parameters,
                  "rebuild": Parameter(False, "-", "re-flag after every outer iteration")}


@hookimpl
def shiftbench_register_shifters():
    return [LNIIPS]
