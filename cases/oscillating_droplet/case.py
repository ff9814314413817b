"""Oscillating droplet (Monaghan & Rafiee, IJNMF 71 (2013) 537; NIIPS paper Table I).

A disk of radius R in the body force f = -Omega^2 x, initial velocity
u = A0 x, v = -A0 y and the consistent pressure P0 (1 - r^2/R^2). The exact
inviscid solution stays an ellipse with semi-axes a (x) and b (y) (derivation in README.md):

    A' = (A^2 + Omega^2)(b^2 - a^2)/(a^2 + b^2),   a' = A a,   b' = -A b

Everything specific to the NIIPS paper (its instants, Table II, its accuracy claims, the
zoomed particle figure) is declared here, not in the core.
"""
from __future__ import annotations

import functools
import math

import numpy as np

from shiftbench import hookimpl
from shiftbench.api import (SMOOTHING_RATIO, Case, Comparison, MeasureContext, Metric, Parameter, ParameterError,
                           ParticleState, Reading, Reference)
from shiftbench.geometry import ellipse_axes, ellipse_outline, lattice_disk

#: the paper's instants: tU/R = 15.687 (3.25 periods) and the end time 20 s
T_PAPER, T_END = 15.687, 20.0
#: the NIIPS paper's Fig. 6: fewer than 7 % of the particles enter L-NIIPS's linear system
PAPER_SYSTEM_SHARE = 0.07
PAPER = "NIIPS conference paper: Table II (relative CPU), text (axis errors, dissipation, flagged share)"


@functools.lru_cache(maxsize=16)
def exact_solution(R: float, A0: float, Omega: float, t_max: float):
    """Dense solution t -> (A [1/s], a [m], b [m]) of the ellipse ODE on [0, t_max]."""
    from scipy.integrate import solve_ivp  # here: 0.5 s of import that a listing never needs

    def rhs(t, y):
        A, a, b = y
        a2, b2 = a * a, b * b
        return [(A * A + Omega * Omega) * (b2 - a2) / (a2 + b2), A * a, -A * b]

    sol = solve_ivp(rhs, (0.0, t_max), [A0, R, R], method="DOP853", rtol=1e-12, atol=1e-14,
                    dense_output=True)
    if not sol.success:
        raise RuntimeError(f"exact droplet solution failed: {sol.message}")
    return sol.sol


def axis_error_split(a, b, a_exact, b_exact) -> dict:
    """The axis errors in two factors, 1 + e = (1 + e_shape)(1 + e_area): the area's share
    s = sqrt(a b / (a b)_exact), the same for both axes, and what is left of each [-]."""
    s = (a * b / (a_exact * b_exact)) ** 0.5
    return {"axis_error_area_part": abs(s - 1.0), "axis_error_a_shape": abs(a / (s * a_exact) - 1.0),
            "axis_error_b_shape": abs(b / (s * b_exact) - 1.0)}


class OscillatingDroplet(Case):
    """2D droplet oscillating in f = -Omega^2 x; exact ellipse solution and energies."""

    name = "oscillating_droplet"
    description = "oscillating droplet in a central force field (Monaghan & Rafiee 2013; NIIPS Table I)"
    parameters = {
        "dx": Parameter(0.01, "m", "initial particle spacing", low=0.0, low_open=True),
        "t_end": Parameter(20.0, "s", "end time", low=0.0, low_open=True),
        "R": Parameter(1.0, "m", "initial radius", low=0.0, low_open=True),
        # bounds far beyond any weakly compressible run, short of float overflow
        "A0": Parameter(1.0, "1/s", "initial strain rate sigma_0 (u = A0 x, v = -A0 y)",
                        low=-1e6, high=1e6),
        "Omega": Parameter(1.0, "1/s", "body-force parameter, f = -Omega^2 x", low=0.0,
                           high=1e6),
        "h_over_dx": SMOOTHING_RATIO,
        "c0": Parameter(15.0, "m/s", "artificial speed of sound", low=0.0, low_open=True),
        "rho0": Parameter(1000.0, "kg/m^3", "reference density", low=0.0, low_open=True),
        "U": Parameter(1.0, "m/s", "reference velocity (Table I)", low=0.0, low_open=True),
        # the fragment does not say how its drop starts; README.md "Initial state"
        "initial_pressure": Parameter("consistent", "-", "consistent: p = P0 (1 - r^2/R^2) "
                                      "(Monaghan & Rafiee 2013); zero: p = 0, rho = rho0",
                                      choices=("consistent", "zero")),
    }
    sample_instants = (T_PAPER, T_END)
    default_suite = "table2"
    metrics = (
        Metric("a_sph", "m", "semi-axis along x from second moments", "a_exact", "semi-axes",
               lower_is_better=None),
        Metric("b_sph", "m", "semi-axis along y from second moments", "b_exact", "semi-axes",
               lower_is_better=None),
        Metric("a_extent", "m", "semi-axis along x from the extent + dx/2", "a_exact",
               lower_is_better=None),
        Metric("b_extent", "m", "semi-axis along y from the extent + dx/2", "b_exact",
               lower_is_better=None),
        Metric("axis_error_a", "-", "|a_sph - a_exact| / a_exact", group="axis errors",
               relative=True),
        Metric("axis_error_b", "-", "|b_sph - b_exact| / b_exact", group="axis errors",
               relative=True),
        Metric("axis_error_area_part", "-", "|s - 1|, s = sqrt(1 + area_error): the axis error "
               "an ellipse of the exact shape and the measured area would have",
               group="axis error split", relative=True),
        Metric("axis_error_a_shape", "-", "|a_sph / (s a_exact) - 1|: the semi-major axis error "
               "the area drift does not explain", group="axis error split", relative=True),
        Metric("axis_error_b_shape", "-", "|b_sph / (s b_exact) - 1|, the same for b",
               group="axis error split", relative=True),
        Metric("axis_error_a_extent", "-", "|a_extent - a_exact| / a_exact (extent measure)",
               relative=True),
        Metric("axis_error_b_extent", "-", "|b_extent - b_exact| / b_exact (extent measure)",
               relative=True),
        Metric("kinetic_energy", "J/m", "sum m |u|^2 / 2", "kinetic_energy_exact", "energies",
               lower_is_better=None),
        Metric("potential_energy", "J/m", "sum m Omega^2 r^2 / 2", "potential_energy_exact",
               "energies", lower_is_better=None),
        Metric("compressible_energy", "J/m", "sum m e(rho), de/drho = p / rho^2",
               lower_is_better=None),
        Metric("mechanical_energy_error", "-",
               "(E_k + E_p + E_c)(t) / (E_k + E_p)(0) - 1 (exact: 0; negative = dissipated)",
               group="mechanical energy error", relative=True),
        Metric("mechanical_energy_error_no_ec", "-", "the same without E_c", relative=True),
        Metric("total_mass", "kg/m", "sum of particle masses", lower_is_better=None),
        Metric("area_error", "-", "a_sph b_sph / (a b)_exact - 1 (inflation of the body)",
               group="area and volume", relative=True),
        Metric("volume_error", "-", "sum(m / rho) / (pi R^2) - 1", group="area and volume",
               relative=True),
    )
    readings = (
        Reading("axis_error_a", T_PAPER), Reading("axis_error_b", T_PAPER),
        Reading("axis_error_a_extent", T_PAPER), Reading("axis_error_b_extent", T_PAPER),
        Reading("mechanical_energy_error", T_END), Reading("area_error", T_END),
        Reading("volume_error", T_END),
        # 15.687 s falls near a trough of every method's axis error: the whole run's measure too
        Reading("axis_error_a", T_END, over="rms"), Reading("axis_error_b", T_END, over="rms"),
        Reading("axis_error_a", T_END, over="max"), Reading("axis_error_b", T_END, over="max"),
        # the axis error split: the area drift's part and the shape's (1 + e = (1 + e_s)(1 + e_A))
        Reading("axis_error_area_part", T_PAPER), Reading("axis_error_a_shape", T_PAPER),
        Reading("axis_error_b_shape", T_PAPER),
    )
    headlines = (Reading("axis_error_a", T_PAPER), Reading("axis_error_b", T_PAPER),
                 Reading("mechanical_energy_error", T_END))
    summary = ("axis_error_a", "axis_error_b", "mechanical_energy_error")
    comparisons = (
        Comparison("dissipation_vs_delta_plus", Reading("mechanical_energy_error", T_END),
                   "delta_plus", "dissipation improvement over explicit shifting:"),
    )
    references = (
        Reference("NIIPS paper: L-NIIPS", PAPER, {
            "axis_error_a@15.687": 0.022, "axis_error_b@15.687": 0.024,
            "dissipation_vs_delta_plus": 0.43, "flagged_mean": "< 7 %", "relative_cpu": 1.36},
            shifter="lniips", dx=0.01),
        Reference("NIIPS paper: Explicit", PAPER, {"relative_cpu": 1.10}, shifter="delta_plus",
                  dx=0.01),
        Reference("NIIPS paper: No-Shifting", PAPER, {"relative_cpu": 1.0}, shifter="no_shifting",
                  dx=0.01),
    )
    min_radius_over_dx = 10.0

    def check(self) -> None:
        if self.R / self.dx < self.min_radius_over_dx:
            raise ParameterError(
                f"dx = {self.dx:g} m is too coarse for {self.name}: "
                f"need dx <= R/{self.min_radius_over_dx:g} = {self.R / self.min_radius_over_dx:g} m")

    @property
    def h(self) -> float:
        return self.h_over_dx * self.dx

    def estimated_particles(self) -> int:
        return int(math.pi * self.R ** 2 / self.dx ** 2)

    def warmup_copy(self) -> "OscillatingDroplet":
        return type(self)(**{**self.params, "dx": self.R / self.min_radius_over_dx})

    # -- initial state -------------------------------------------------------------------------
    def build(self, eos) -> ParticleState:
        """Lattice disk with u = A0 x, v = -A0 y, p = P0 (1 - r^2/R^2) (or p = 0 with
        initial_pressure = "zero"), rho from eos, m = rho dx^2."""
        pos = lattice_disk(self.R, self.dx)  # nodes at (k + 1/2) dx, r < R
        n = pos.shape[1]
        p0 = self.rho0 * (self.A0 ** 2 + self.Omega ** 2) * self.R ** 2 / 2.0
        if self.initial_pressure == "zero":  # the pressure builds up from the body force
            p0 = 0.0
        pressure = p0 * (1.0 - (pos[0] ** 2 + pos[1] ** 2) / self.R ** 2)
        data = np.empty((5, n))
        data[0:2] = pos
        data[2] = self.A0 * pos[0]
        data[3] = -self.A0 * pos[1]
        data[4] = eos.density(pressure)
        state = ParticleState(data, data[4] * self.dx ** 2)
        self._e0 = self.energies(state, eos)
        return state

    def add_body_force(self, pos: np.ndarray, acc: np.ndarray) -> None:
        """Centripetal-like field -Omega^2 x (README.md); a kept buffer, no temporaries."""
        if self.Omega == 0.0:
            return
        if getattr(self, "_force", None) is None or self._force.shape != pos.shape:
            self._force = np.empty_like(pos)
        np.multiply(pos, -self.Omega ** 2, out=self._force)
        acc += self._force

    # -- exact solution and metrics ------------------------------------------------------------
    def exact(self, t: float) -> tuple[float, float, float]:
        """(A, a, b) of the inviscid solution at t [s]."""
        A, a, b = exact_solution(self.R, self.A0, self.Omega, max(self.t_end, 20.0))(t)
        return float(A), float(a), float(b)

    def exact_energies(self, t: float) -> tuple[float, float]:
        """(E_k, E_p) [J/m] of the exact solution (README.md)."""
        A, a, b = self.exact(t)
        common = self.rho0 * math.pi * a * b * (a * a + b * b) / 8.0
        return common * A * A, common * self.Omega ** 2

    def energies(self, state: ParticleState, eos) -> tuple[float, float, float]:
        """(kinetic, potential, compressible) energy [J/m] of the particles (``eos``: the
        solver's equation of state)."""
        m, d = state.mass, state.data
        ek = 0.5 * float(np.dot(m, d[2] ** 2 + d[3] ** 2))
        ep = 0.5 * self.Omega ** 2 * float(np.dot(m, d[0] ** 2 + d[1] ** 2))
        with np.errstate(invalid="ignore", divide="ignore"):  # a diverged state gives NaN
            ec = float(np.dot(m, eos.energy(d[4])))
        return ek, ep, ec

    def measure(self, state: ParticleState, t: float, ctx: MeasureContext) -> dict[str, float]:
        a, b, a_ext, b_ext = ellipse_axes(state.mass, state.data[0], state.data[1], self.dx)
        _, a_ex, b_ex = self.exact(t)
        ek, ep, ec = self.energies(state, ctx.eos)
        ek0, ep0, ec0 = self._e0
        ek_ex, ep_ex = self.exact_energies(t)
        mech0 = ek0 + ep0
        return {
            "a_sph": a, "b_sph": b, "a_extent": a_ext, "b_extent": b_ext,
            "a_exact": a_ex, "b_exact": b_ex,
            "axis_error_a": abs(a - a_ex) / a_ex, "axis_error_b": abs(b - b_ex) / b_ex,
            **axis_error_split(a, b, a_ex, b_ex),
            "axis_error_a_extent": abs(a_ext - a_ex) / a_ex,
            "axis_error_b_extent": abs(b_ext - b_ex) / b_ex,
            "kinetic_energy": ek, "potential_energy": ep, "compressible_energy": ec,
            "kinetic_energy_exact": ek_ex, "potential_energy_exact": ep_ex,
            "mechanical_energy_error": (ek + ep + ec - (ek0 + ep0 + ec0)) / mech0,
            "mechanical_energy_error_no_ec": (ek + ep - mech0) / mech0,
            "total_mass": float(state.mass.sum()),
            "area_error": a * b / (a_ex * b_ex) - 1.0,
            "volume_error": float(state.volume.sum()) / (math.pi * self.R ** 2) - 1.0,
        }

    def exact_outline(self, t: float) -> np.ndarray:
        _, a, b = self.exact(t)
        return ellipse_outline(a, b)

    @classmethod
    def report_tables(cls, report) -> list[str]:
        """The NIIPS paper's claims against the measured values (claims.md, generated from the
        report's tables; cases/oscillating_droplet/claims.py)."""
        from shiftbench_cases.oscillating_droplet import claims
        return claims.write(report)

    @classmethod
    def report_figures(cls, report) -> list[str]:
        """The paper's Figs. 3-4: particles at tU/R = 15.687 with two zooms (tip of the major
        axis, flank of the minor axis), one row per method, per dx; and its Fig. 6: the share
        of particles in the linear system over the run."""
        from shiftbench_cases.oscillating_droplet.figures import system_share_figures, zoom_figures
        return zoom_figures(report, T_PAPER) + system_share_figures(report, PAPER_SYSTEM_SHARE)


@hookimpl
def shiftbench_register_cases():
    return [OscillatingDroplet]
