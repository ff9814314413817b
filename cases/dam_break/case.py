"""2D dam break: a water column H high and 2H wide collapses in a tank 5.366 H long and hits
the far wall (Colagrossi & Landrini, JCP 191 (2003) 448; the delta-SPH runs of Marrone et
al., CMAME 200 (2011) 1526; Buchner's experiment, TU Delft 2002).

Reference data (reference/*.csv, digitised, with their sources in the files and README.md):
the surge front before the impact, the pressure at a probe on the far wall at 0.2 H. Time is
shown as t sqrt(g / H) in the README; the tables and columns are in SI units.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from shiftbench import hookimpl
from shiftbench.api import (SMOOTHING_RATIO, Case, MeasureContext, Metric, Parameter, ParticleState,
                            Reading, WallParticles, resolution_parameters)
from shiftbench.geometry import lattice_rectangle, tank_walls
from shiftbench.probes import shepard_mean

REFERENCE = Path(__file__).resolve().parent / "reference"
#: instants t sqrt(g/H) of the particle figures of Marrone et al. (2011)
FIGURE_INSTANTS = (1.5, 2.36, 3.0, 5.7, 6.45)


def _reference(name: str) -> np.ndarray:
    """(2, M) columns of a reference CSV (comment lines start with #, then a header)."""
    import pandas as pd
    return pd.read_csv(REFERENCE / name, comment="#").to_numpy(float).T


def _interp(t, ts, vs) -> float:
    """vs at t by linear interpolation, NaN outside [ts[0], ts[-1]]."""
    if t < ts[0] or t > ts[-1]:
        return float("nan")
    return float(np.interp(t, ts, vs))


class DamBreak(Case):
    """Collapse of a water column in a tank with solid walls."""

    name = "dam_break"
    description = "2D dam break (Colagrossi & Landrini 2003, Marrone 2011): walls, violent impact"
    parameters = {
        **resolution_parameters(0.012, "H_over_dx", "particles per column height"),
        "t_end": Parameter(1.735, "s", "end time (default t sqrt(g/H) = 7 at H = 0.6 m)",
                           low=0.0, low_open=True),
        "H": Parameter(0.6, "m", "column height (0.6 m in Buchner's experiment)", low=0.0,
                       low_open=True),
        "g": Parameter(9.81, "m/s^2", "gravity", low=0.0, low_open=True),
        "rho0": Parameter(1000.0, "kg/m^3", "reference density", low=0.0, low_open=True),
        "c0_over_sqrt_gH": Parameter(20.0, "-", "speed of sound over sqrt(g H) (Marrone 2011: "
                                     "40, with 20 giving similar results)", low=1.0),
        "alpha": Parameter(0.02, "-", "artificial viscosity alpha of the solver's alpha h c0 "
                           "term (Marrone 2011)", low=0.0),
        "tank_length_over_H": Parameter(5.366, "-", "tank length over H", low=2.5),
        "tank_height_over_H": Parameter(6.0, "-", "height of the tank over H; closed at the "
                                        "top (open and 3 H high, single particles of the "
                                        "run-up left over the far wall at H/dx = 20, and "
                                        "reached 6 H: measured)", low=1.5),
        "h_over_dx": SMOOTHING_RATIO,
    }
    #: free-slip as in Marrone et al. (2011): with the artificial viscosity (alpha = 0.02 is a
    #: nu 3-4 orders above water's) a no-slip bottom slowed the front (H/dx = 20: front error
    #: 30 % against 14 %, energy loss at t sqrt(g/H) = 7 0.81 against 0.39, measured)
    wall_slip = "free_slip"
    sample_dt = 0.01
    metrics = (
        Metric("front_position", "m", "largest x of the fluid (the surge front); the reference "
               "(Martin & Moyce 1952) until it reaches the far wall", "front_position_reference",
               "surge front", lower_is_better=None),
        Metric("front_position_error", "-", "mean |front - reference| / H over the samples so "
               "far that have a reference (Martin & Moyce 1952; 0 before the first)", relative=True),
        Metric("probe_pressure", "p/(rho0 g H)", "pressure on the far wall at x = L, y = 0.2 H "
               "(Shepard mean over fluid and wall particles within 2h)",
               "probe_pressure_reference", "probe pressure", lower_is_better=None, smooth=5),
        Metric("probe_pressure_error", "-", "mean |probe - reference| over the samples so far "
               "that have a reference (Buchner 2002; 0 before the first)"),
        Metric("kinetic_energy", "-", "E_k / (E_p(0) - E_p,rest)", group="energy budget",
               lower_is_better=None),
        Metric("mechanical_energy_loss", "-", "-(E_k + E_p + E_c - E(0)) / (E_p(0) - E_p,rest):"
               " the share of the available energy dissipated", group="energy budget",
               lower_is_better=None),
        Metric("fluid_in_walls", "-", "fluid particles past a wall face (x < 0, x > L, y < 0, "
               "y above the lid)",
               group="wall penetration"),
        Metric("fluid_in_walls_max", "-", "the largest fluid_in_walls at any sample so far",
               group="wall penetration"),
        Metric("spilled", "-", "fluid particles out of the tank (beyond its walls)",
               group="wall penetration"),
    )
    readings = (
        Reading("front_position_error"), Reading("probe_pressure_error"),
        Reading("mechanical_energy_loss"), Reading("fluid_in_walls_max"), Reading("spilled"),
    )
    headlines = (Reading("probe_pressure_error"), Reading("front_position_error"))
    summary = ("front_position_error", "probe_pressure_error", "mechanical_energy_loss")
    default_suite = "dam_break"
    has_walls = True
    resolution = ("H", "H_over_dx")

    def __init__(self, **overrides) -> None:
        super().__init__(**overrides)
        # readings and snapshots at the instants of Marrone et al.'s figures, in seconds
        self.sample_instants = tuple(s * self.time_scale for s in FIGURE_INSTANTS)

    @property
    def time_scale(self) -> float:
        """sqrt(H / g) [s]: t sqrt(g/H) = 1 at this time."""
        return math.sqrt(self.H / self.g)

    @property
    def c0(self) -> float:
        return self.c0_over_sqrt_gH * math.sqrt(self.g * self.H)

    @property
    def U(self) -> float:
        """Reference speed sqrt(2 g H) [m/s] (the front's speed scale)."""
        return math.sqrt(2.0 * self.g * self.H)

    @property
    def L(self) -> float:
        return self.tank_length_over_H * self.H

    def check(self) -> None:
        self.require_spacings("H", 10)

    def estimated_particles(self) -> int:
        n = round(self.H / self.dx)
        return int(2 * n * n)

    def warmup_copy(self) -> "DamBreak":
        return type(self)(**{**self.params, "H_over_dx": 10.0})

    def add_body_force(self, pos, acc) -> None:
        acc[1] -= self.g

    def build(self, eos) -> ParticleState:
        """Column on the lattice with the hydrostatic pressure; a tank
        tank_height_over_H * H high, closed, whose walls
        are ceil(2h/dx) layers thick; masses rho dx^2 (fluid), rho0 dx^2 (walls)."""
        pos = lattice_rectangle(0.0, 0.0, 2.0 * self.H, self.H, self.dx)
        data = np.zeros((5, pos.shape[1]))
        data[0:2] = pos
        data[4] = eos.density(self.rho0 * self.g * (self.H - pos[1]))
        layers = math.ceil(2.0 * self.h / self.dx - 1e-9)
        self.wall_thickness = layers * self.dx
        wall = tank_walls(self.L, self.tank_height_over_H * self.H, self.dx, layers, closed=True)
        self.L_fluid = round(self.L / self.dx) * self.dx  # the tank's inner length on the lattice
        walls = WallParticles(wall, np.zeros(wall.shape[1]), ("tank",),
                              np.full(wall.shape[1], self.rho0 * self.dx ** 2), self.rho0)
        mass = data[4] * self.dx ** 2
        self._e_avail = self._available_energy(mass.sum())
        self._e0 = None
        self._front_err: list[float] = []
        self._probe_err: list[float] = []
        self._in_walls_max = 0.0
        self._probe = np.array([self.L_fluid, 0.2 * self.H])
        front = _reference("martin_moyce_1952_front.csv")
        a = 2.0 * self.H  # the column's base width
        self._front_ref = (front[0] / math.sqrt(2.0 * self.g / a), front[1] * a)
        probe = _reference("buchner_2002_probe_pressure.csv")
        self._probe_ref = (probe[0] * self.time_scale, probe[1])
        return ParticleState(np.ascontiguousarray(data), mass, walls)

    def _available_energy(self, mass: float) -> float:
        """E_p(0) - E_p at rest [J/m]: the column's potential energy minus that of the same
        water at rest, spread over the tank floor."""
        depth = mass / (self.rho0 * self.L)
        return self.g * (mass * self.H / 2.0 - mass * depth / 2.0)

    def _probe_pressure(self, state, eos) -> float:
        """Shepard mean of p over fluid and wall particles within 2h of the probe."""
        p = eos.pressure(state.data[4])
        return float(shepard_mean(self._probe[:, None], state, p, state.walls.p, self.h)[0])

    def measure(self, state: ParticleState, t: float, ctx: MeasureContext) -> dict[str, float]:
        x, y, u, v, rho = state.data
        m = state.mass
        ek = 0.5 * float(np.dot(m, u * u + v * v))
        ep = self.g * float(np.dot(m, y))
        ec = float(np.dot(m, ctx.eos.energy(rho)))
        if self._e0 is None:
            self._e0 = ek + ep + ec
        front = float(x.max())
        front_ref = _interp(t, *self._front_ref)
        if front_ref >= self.L_fluid:  # the experiment's front is past our wall: no reference
            front_ref = float("nan")
        if not math.isnan(front_ref):
            self._front_err.append(abs(front - front_ref) / self.H)
        probe = self._probe_pressure(state, ctx.eos) / (self.rho0 * self.g * self.H)
        probe_ref = _interp(t, *self._probe_ref)
        if not math.isnan(probe_ref):
            self._probe_err.append(abs(probe - probe_ref))
        top = self.tank_height_over_H * self.H
        inside = (x < 0.0) | (x > self.L_fluid) | (y < 0.0) | (y > top)
        t = self.wall_thickness  # beyond the walls: out of the tank
        spilled = (x < -t) | (x > self.L_fluid + t) | (y < -t) | (y > top + t)
        in_walls = float(np.count_nonzero(inside & ~spilled))
        self._in_walls_max = max(self._in_walls_max, in_walls)
        return {
            "front_position": front, "front_position_reference": front_ref,
            "front_position_error": float(np.mean(self._front_err)) if self._front_err else 0.0,
            "probe_pressure": probe, "probe_pressure_reference": probe_ref,
            "probe_pressure_error": float(np.mean(self._probe_err)) if self._probe_err else 0.0,
            "kinetic_energy": ek / self._e_avail,
            "mechanical_energy_loss": -(ek + ep + ec - self._e0) / self._e_avail,
            "fluid_in_walls": in_walls,
            "fluid_in_walls_max": self._in_walls_max,
            "spilled": float(np.count_nonzero(spilled)),
        }


@hookimpl
def shiftbench_register_cases():
    return [DamBreak]
