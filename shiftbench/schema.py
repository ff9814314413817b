"""The columns every run's tables share, importable without numba (the report reads them)."""
from __future__ import annotations

from shiftbench.api import Metric

#: the accuracy table's column of CPU time over the baseline's in the same cell
RELATIVE_CPU = "relative_cpu"

#: what the runner measures besides the case's metrics (the same for every case)
DIAGNOSTICS = (
    Metric("flagged_fraction_mean", "-", "share of particles the shifter moved per step, mean "
           "over the steps since the previous sample", group="shifted particles", relative=True,
           lower_is_better=None),
    Metric("flagged_fraction_max", "-", "share of particles the shifter moved per step, "
           "largest over the steps since the previous sample", group="shifted particles",
           relative=True, lower_is_better=None),
    Metric("wall_limited_fraction_mean", "-", "share of particles whose shift the solver "
           "restricted next to a wall, mean over the steps since the previous sample",
           group="shifted particles", relative=True, lower_is_better=None),
    Metric("wall_returned", "-", "fluid particles the solver put back out of a wall over the "
           "steps since the previous sample (wcsph.wall_return; docs/equations.md §9.6)",
           group="wall penetration", lower_is_better=None),
    Metric("max_shift_over_dx", "dx", "largest shift of the sampled step", group="largest shift",
           lower_is_better=None, limit="shift_cap_dx"),
    Metric("linf_h_gradc", "-", "max h|grad C| over the non-free-surface particles",
           group="particle disorder"),
    Metric("linf_h_gradc_interior", "-", "max h|grad C| over particles deeper than 2h",
           group="particle disorder"),
    Metric("mean_h_gradc_interior", "-", "mean h|grad C| over particles deeper than 2h",
           group="particle disorder"),
    Metric("free_surface_fraction", "-", "share of particles detected as free surface",
           relative=True, lower_is_better=None),
    Metric("mass_change", "-", "fluid mass over the start's, minus 1 (an inflow changes it)",
           group="conservation", relative=True),
    Metric("volume_change", "-", "fluid volume sum m / rho over the start's, minus 1",
           group="conservation", relative=True),
    Metric("momentum_x", "-", "fluid x momentum sum m u over M U_ref (walls and body forces "
           "change it)", group="conservation", lower_is_better=None),
    Metric("momentum_y", "-", "fluid y momentum sum m v over M U_ref", group="conservation",
           lower_is_better=None),
)
#: the fields of every particle snapshot (a case's snapshot_fields may add others)
SNAPSHOT_FIELDS = ("x", "y", "speed", "u", "v", "p", "shift_x", "shift_y", "free_surface",
                   "near_surface", "moved", "wall_x", "wall_y")
#: identification columns of a time-series row (not metrics)
IDENT = ("run_id", "attempt", "case", "shifter", "label", "solver", "dx", "repeat", "step", "t")
#: columns a case's measure() may not return: the runner writes them
RESERVED = frozenset(IDENT) | {m.name for m in DIAGNOSTICS} | {
    "flagged_fraction", "flagged_fraction_max", "shift_iterations", "system_size", "residual"}
