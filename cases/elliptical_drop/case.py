"""Monaghan's elliptical drop (J. J. Monaghan, JCP 110 (1994) 399; PySPH's elliptical_drop example).

A disk of radius R with no body force, started with u = -A0 x, v = A0 y and the consistent
pressure rho0 A0^2 (R^2 - r^2) / 2. The inviscid incompressible solution stays an ellipse
with semi-axes R a along x (the minor one) and R / a along y (the major one), where

    dA/dt = A^2 (a^4 - 1) / (a^4 + 1),   da/dt = -a A,   A(0) = A0, a(0) = 1

(derivation in README.md). Defaults are PySPH's (c0 = 1400 m/s, rho0 = 1, R = 1 m,
A0 = 100 1/s, t_end = 0.0076 s, dx = 0.025 m, a lattice node at the centre), so our
numbers can be set beside theirs.
"""
from __future__ import annotations

import functools
import math

import numpy as np

from shiftbench import hookimpl
from shiftbench.api import (SMOOTHING_RATIO, Case, MeasureContext, Metric, Parameter, ParameterError, ParticleState,
                           Reading)
from shiftbench.geometry import ellipse_axes, ellipse_outline, lattice_disk


@functools.lru_cache(maxsize=16)
def exact_solution(A0: float, t_max: float):
    """Dense solution t -> (A [1/s], a [-]) of the elliptical-drop ODE on [0, t_max]."""
    from scipy.integrate import solve_ivp  # here: 0.5 s of import that a listing never needs

    def rhs(t, y):
        A, a = y
        a4 = a ** 4
        return [A * A * (a4 - 1.0) / (a4 + 1.0), -a * A]

    sol = solve_ivp(rhs, (0.0, t_max), [A0, 1.0], method="DOP853", rtol=1e-12, atol=1e-14,
                    dense_output=True)
    if not sol.success:
        raise RuntimeError(f"exact elliptical-drop solution failed: {sol.message}")
    return sol.sol


class EllipticalDrop(Case):
    """Free disk stretched into an ellipse, no body force; exact semi-axes and kinetic energy."""

    name = "elliptical_drop"
    description = "Monaghan's elliptical drop (JCP 1994), PySPH's setup: free surface, no body force"
    parameters = {
        "dx": Parameter(0.025, "m", "initial particle spacing", low=0.0, low_open=True),
        "t_end": Parameter(0.0076, "s", "end time", low=0.0, low_open=True),
        "R": Parameter(1.0, "m", "initial radius", low=0.0, low_open=True),
        # bounds that keep the exact solution's ODE and the time scale 1/A0 finite
        "A0": Parameter(100.0, "1/s", "initial strain rate (u = -A0 x, v = A0 y)",
                        low=1e-6, high=1e6),
        "h_over_dx": SMOOTHING_RATIO,
        "c0": Parameter(1400.0, "m/s", "artificial speed of sound", low=0.0, low_open=True),
        "rho0": Parameter(1.0, "kg/m^3", "reference density", low=0.0, low_open=True),
        "lattice_offset": Parameter(0.0, "dx", "lattice nodes at (k + offset) dx: 0 puts one "
                                    "at the centre (PySPH), 0.5 as the droplet", low=0.0,
                                    high=0.5),
    }
    sample_dt = 2e-4
    sample_instants = (0.0038,)
    default_suite = "elliptical_drop"
    min_radius_over_dx = 10.0
    metrics = (
        Metric("semi_major", "m", "semi-axis along y from second moments", "semi_major_exact",
               "semi-axes", lower_is_better=None),
        Metric("semi_minor", "m", "semi-axis along x from second moments", "semi_minor_exact",
               "semi-axes", lower_is_better=None),
        Metric("semi_major_extent", "m", "half the y extent + dx/2", "semi_major_exact",
               lower_is_better=None),
        Metric("semi_minor_extent", "m", "half the x extent + dx/2", "semi_minor_exact",
               lower_is_better=None),
        Metric("semi_major_max_y", "m", "max y of the particles (the measure PySPH prints)",
               "semi_major_exact", lower_is_better=None),
        Metric("axis_error_major", "-", "|semi_major - exact| / exact", group="axis errors",
               relative=True),
        Metric("axis_error_minor", "-", "|semi_minor - exact| / exact", group="axis errors",
               relative=True),
        Metric("axis_error_major_extent", "-", "|semi_major_extent - exact| / exact",
               relative=True),
        Metric("axis_error_minor_extent", "-", "|semi_minor_extent - exact| / exact",
               relative=True),
        Metric("kinetic_energy", "J/m", "sum m |u|^2 / 2", "kinetic_energy_exact",
               "kinetic energy", lower_is_better=None),
        Metric("kinetic_energy_error", "-", "kinetic_energy / kinetic_energy_exact - 1",
               relative=True),
        Metric("area_error", "-", "semi_major semi_minor / R^2 - 1 (exact: 0)",
               group="area and volume", relative=True),
        Metric("volume_error", "-", "sum(m / rho) / (pi R^2) - 1", group="area and volume",
               relative=True),
    )
    readings = (
        Reading("axis_error_major"), Reading("axis_error_minor"),
        Reading("axis_error_major_extent"), Reading("axis_error_minor_extent"),
        Reading("kinetic_energy_error"), Reading("area_error"), Reading("volume_error"),
    )
    headlines = (Reading("axis_error_minor"),)
    summary = ("axis_error_major", "axis_error_minor", "kinetic_energy_error")

    @property
    def U(self) -> float:
        """Reference velocity [m/s]: the largest initial speed, A0 R."""
        return self.A0 * self.R

    def check(self) -> None:
        if self.R / self.dx < self.min_radius_over_dx:
            raise ParameterError(
                f"dx = {self.dx:g} m is too coarse for {self.name}: "
                f"need dx <= R/{self.min_radius_over_dx:g} = {self.R / self.min_radius_over_dx:g} m")

    def estimated_particles(self) -> int:
        return int(math.pi * self.R ** 2 / self.dx ** 2)

    def warmup_copy(self) -> "EllipticalDrop":
        return type(self)(**{**self.params, "dx": self.R / self.min_radius_over_dx})

    def build(self, eos) -> ParticleState:
        """Lattice disk, u = -A0 x, v = A0 y, p = rho0 A0^2 (R^2 - r^2) / 2, m = rho dx^2."""
        pos = lattice_disk(self.R, self.dx, self.lattice_offset)
        r2 = pos[0] ** 2 + pos[1] ** 2
        data = np.empty((5, pos.shape[1]))
        data[0:2] = pos
        data[2] = -self.A0 * pos[0]
        data[3] = self.A0 * pos[1]
        data[4] = eos.density(0.5 * self.rho0 * self.A0 ** 2 * (self.R ** 2 - r2))
        return ParticleState(data, data[4] * self.dx ** 2)

    def exact(self, t: float) -> tuple[float, float, float]:
        """(A [1/s], semi-minor R a [m], semi-major R / a [m]) at t [s]."""
        A, a = exact_solution(self.A0, max(self.t_end, 0.0076))(t)
        return float(A), self.R * float(a), self.R / float(a)

    def exact_kinetic_energy(self, t: float) -> float:
        """rho0 pi A^2 ab (a^2 + b^2) / 8 [J/m] over the ellipse of semi-axes a, b."""
        A, a, b = self.exact(t)
        return self.rho0 * math.pi * A * A * a * b * (a * a + b * b) / 8.0

    def measure(self, state: ParticleState, t: float, ctx: MeasureContext) -> dict[str, float]:
        x, y, m = state.data[0], state.data[1], state.mass
        minor, major, minor_ext, major_ext = ellipse_axes(m, x, y, self.dx)
        _, minor_ex, major_ex = self.exact(t)
        ek = 0.5 * float(np.dot(m, state.data[2] ** 2 + state.data[3] ** 2))
        ek_ex = self.exact_kinetic_energy(t)
        return {
            "semi_major": major, "semi_major_exact": major_ex, "semi_minor": minor,
            "semi_minor_exact": minor_ex, "semi_major_extent": major_ext,
            "semi_minor_extent": minor_ext, "semi_major_max_y": float(y.max()),
            "axis_error_major": abs(major - major_ex) / major_ex,
            "axis_error_minor": abs(minor - minor_ex) / minor_ex,
            "axis_error_major_extent": abs(major_ext - major_ex) / major_ex,
            "axis_error_minor_extent": abs(minor_ext - minor_ex) / minor_ex,
            "kinetic_energy": ek, "kinetic_energy_exact": ek_ex,
            "kinetic_energy_error": ek / ek_ex - 1.0,
            "area_error": major * minor / self.R ** 2 - 1.0,
            "volume_error": float(state.volume.sum()) / (math.pi * self.R ** 2) - 1.0,
        }

    def exact_outline(self, t: float) -> np.ndarray:
        _, minor, major = self.exact(t)
        return ellipse_outline(minor, major)


@hookimpl
def shiftbench_register_cases():
    return [EllipticalDrop]
