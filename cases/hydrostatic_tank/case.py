"""A pool of depth H at rest in an open tank of width W with solid walls (Adami, Hu & Adams,
JCP 231 (2012) 7057, Sec. 4.1 runs the same test).

The exact solution is the initial state: u = 0 and p = rho0 g (H - y) for ever. What it
measures is what a wall boundary and a shifter must not do: set the pool in motion, bend
the free surface, get the wall pressure wrong, or let fluid into a wall.
"""
from __future__ import annotations

import math

import numpy as np

from shiftbench import hookimpl
from shiftbench.api import (SMOOTHING_RATIO, Case, MeasureContext, Metric, Parameter, ParticleState,
                           Reading, WallParticles)
from shiftbench.geometry import lattice_rectangle, tank_walls


class HydrostaticTank(Case):
    """Still water in a tank: u = 0, p = rho0 g (H - y)."""

    name = "hydrostatic_tank"
    description = "a still pool in a walled tank: walls and shifters must keep it still"
    parameters = {
        "dx": Parameter(0.05, "m", "particle spacing (H/dx particles per depth)", low=0.0,
                        low_open=True),
        "t_end": Parameter(2.0, "s", "end time", low=0.0, low_open=True),
        "H": Parameter(1.0, "m", "water depth", low=0.0, low_open=True),
        "W_over_H": Parameter(2.0, "-", "tank width over depth", low=0.5, high=20.0),
        "g": Parameter(9.81, "m/s^2", "gravity", low=0.0, low_open=True),
        "rho0": Parameter(1000.0, "kg/m^3", "reference density", low=0.0, low_open=True),
        "c0_over_sqrt_gH": Parameter(10.0, "-", "speed of sound over sqrt(g H)", low=1.0),
        "alpha": Parameter(0.02, "-", "artificial viscosity alpha of the alpha h c0 term",
                           low=0.0),
        "h_over_dx": SMOOTHING_RATIO,
    }
    #: the dam break's wall condition, so that this case checks the walls it runs on
    wall_slip = "free_slip"
    sample_dt = 0.05
    default_suite = "hydrostatic_tank"
    has_walls = True
    metrics = (
        Metric("max_speed_ratio", "-", "max |u| / sqrt(g H) over the fluid (0 exact)",
               group="velocity", relative=True),
        Metric("wall_pressure_error", "-", "mean |p_w - rho0 g (H - y_w)| / (rho0 g H) over the "
               "bottom wall's first layer away from the corners", group="pressure error",
               relative=True),
        Metric("pressure_error", "-", "mean |p - rho0 g (H - y)| / (rho0 g H) over the fluid",
               group="pressure error", relative=True),
        Metric("surface_height_spread", "dx", "std of the top fluid particle's height per "
               "column, in dx (0 when flat)", group="free surface"),
        Metric("surface_height_change", "dx", "mean top height minus its t = 0 value, in dx",
               group="free surface", lower_is_better=None),
        Metric("fluid_in_walls", "-", "fluid particles past the first row of wall particles",
               group="wall penetration"),
    )
    readings = tuple(Reading(m.name) for m in metrics)
    headlines = (Reading("max_speed_ratio"),)
    summary = ("max_speed_ratio", "wall_pressure_error", "fluid_in_walls")

    @property
    def c0(self) -> float:
        return self.c0_over_sqrt_gH * math.sqrt(self.g * self.H)

    @property
    def U(self) -> float:
        """Reference speed sqrt(g H) [m/s]."""
        return math.sqrt(self.g * self.H)

    @property
    def W(self) -> float:
        return self.W_over_H * self.H

    @property
    def layers(self) -> int:
        """Wall layers: enough to fill the kernel support 2h."""
        return math.ceil(2.0 * self.h / self.dx - 1e-9)

    def check(self) -> None:
        self.require_spacings("H", 4)

    def estimated_particles(self) -> int:
        return int(round(self.W / self.dx) * round(self.H / self.dx))

    def warmup_copy(self) -> "HydrostaticTank":
        return type(self)(**{**self.params, "dx": self.H / 5})

    def add_body_force(self, pos, acc) -> None:
        acc[1] -= self.g

    def build(self, eos) -> ParticleState:
        """Fluid on the lattice with the hydrostatic pressure; three wall layers (h = 1.5 dx)."""
        pos = lattice_rectangle(0.0, 0.0, self.W, self.H, self.dx)
        data = np.zeros((5, pos.shape[1]))
        data[0:2] = pos
        data[4] = eos.density(self.rho0 * self.g * (self.H - pos[1]))
        wall = tank_walls(self.W, 1.5 * self.H, self.dx, self.layers)
        walls = WallParticles(wall, np.zeros(wall.shape[1]), ("tank",),
                              np.full(wall.shape[1], self.rho0 * self.dx ** 2), self.rho0)
        self._columns = np.round(pos[0] / self.dx - 0.5).astype(int)
        self._top0 = self._top_heights(pos).mean()
        bottom = (wall[1] > -self.dx) & (wall[0] > 2 * self.h) & (wall[0] < self.W - 2 * self.h)
        self._bottom = np.flatnonzero(bottom)
        return ParticleState(np.ascontiguousarray(data), data[4] * self.dx ** 2, walls)

    def _top_heights(self, pos) -> np.ndarray:
        """Height of the highest fluid particle of each initial column."""
        top = np.full(self._columns.max() + 1, -np.inf)
        np.maximum.at(top, self._columns, pos[1])
        return top

    def measure(self, state: ParticleState, t: float, ctx: MeasureContext) -> dict[str, float]:
        x, y = state.data[0], state.data[1]
        rgh = self.rho0 * self.g * self.H
        p = ctx.eos.pressure(state.data[4])
        w = state.walls
        wp = w.p[self._bottom]
        top = self._top_heights(state.pos)
        half = 0.5 * self.dx  # past the first row of wall particles
        inside = (x < -half) | (x > self.W + half) | (y < -half)
        return {
            "max_speed_ratio": float(np.hypot(state.data[2], state.data[3]).max()) / self.U,
            "wall_pressure_error": float(np.abs(
                wp - self.rho0 * self.g * (self.H - w.pos[1, self._bottom])).mean()) / rgh,
            "pressure_error": float(np.abs(p - self.rho0 * self.g * (self.H - y)).mean()) / rgh,
            "surface_height_spread": float(top.std()) / self.dx,
            "surface_height_change": float(top.mean() - self._top0) / self.dx,
            "fluid_in_walls": float(np.count_nonzero(inside)),
        }


@hookimpl
def shiftbench_register_cases():
    return [HydrostaticTank]
