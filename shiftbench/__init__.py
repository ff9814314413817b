"""shiftbench: a benchmark of particle-shifting methods for weakly-compressible SPH."""
import pluggy

__version__ = "0.1.0"

#: decorator for plugin hook implementations: ``@shiftbench.hookimpl``
hookimpl = pluggy.HookimplMarker("shiftbench")

from shiftbench.api import (  # noqa: E402  (hookimpl must exist before plugins import it)
    Case, Parameter, ParameterError, ParticleState, ShiftContext, Shifter, ShiftResult, Solver,
)

__all__ = ["hookimpl", "Case", "Parameter", "ParameterError", "ParticleState", "ShiftContext",
           "Shifter", "ShiftResult", "Solver", "__version__"]
