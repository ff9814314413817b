"""A square of side D accelerated from rest to U through a closed tank of still fluid
(SPHERIC validation test 6, after Colagrossi; the setup of PySPH's SPHERIC test-6 example).

Tank 10 D x 5 D, the square's centre starting at (1.5 D, 2.5 D); its acceleration is the
Gaussian a(t) = A exp(-(t - b)^2 / (2 c^2)) with A = 2.8209512 U^2/D, b = 0.525652151 D/U,
c = 0.14142151 D/U: PySPH's fit of the test's Motion.dat, whose integral brings the speed
to U by t ~ 1 D/U. Re = U D / nu, no gravity, no free surface.
"""
from __future__ import annotations

import math

import numpy as np

from shiftbench import hookimpl
from shiftbench.api import (SMOOTHING_RATIO, Case, MeasureContext, Metric, Parameter, ParticleState,
                            Reading, WallParticles, resolution_parameters)
from shiftbench.geometry import lattice_rectangle, tank_walls

#: PySPH's Gaussian fit of the SPHERIC test-6 acceleration, in units of U and D
GAUSS_A, GAUSS_B, GAUSS_C = 2.8209512, 0.525652151, 0.14142151


class MovingSquare(Case):
    """Square moving through a closed tank at a given Reynolds number."""

    name = "moving_square"
    description = "SPHERIC test 6: a square moving through a closed tank (Re = 50/100/150)"
    parameters = {
        **resolution_parameters(0.05, "D_over_dx", "particles per square side"),
        "t_end": Parameter(8.0, "s", "end time (8 D/U as in PySPH's example: the square's "
                           "front is then 0.53 D from the far wall)", low=0.0, low_open=True),
        "Re": Parameter(100.0, "-", "Reynolds number U D / nu", low=0.0, low_open=True),
        "D": Parameter(1.0, "m", "square side", low=0.0, low_open=True),
        "U": Parameter(1.0, "m/s", "final speed of the square", low=0.0, low_open=True),
        "rho0": Parameter(1.0, "kg/m^3", "reference density", low=0.0, low_open=True),
        "c0_over_U": Parameter(20.0, "-", "speed of sound over U", low=5.0),
        "h_over_dx": SMOOTHING_RATIO,
    }
    wall_slip = "no_slip"
    sample_dt = 0.05
    metrics = (
        Metric("drag_coefficient", "-", "C_D = -F_x / (rho0 U^2 D / 2), F the fluid's force on "
               "the square (pressure + viscous)", group="force coefficients",
               lower_is_better=None, smooth=5),
        Metric("pressure_drag_coefficient", "-", "the pressure part of C_D",
               group="force coefficients", lower_is_better=None),
        Metric("lift_coefficient", "-", "C_L = F_y / (rho0 U^2 D / 2)", group="force coefficients",
               lower_is_better=None, smooth=5),
        Metric("square_speed", "m/s", "the prescribed speed of the square",
               lower_is_better=None),
        Metric("drag_coefficient_mean", "-", "time average of C_D over the samples with "
               "3 D/U <= t <= 7 D/U so far (after the start, before the far wall; the "
               "instantaneous C_D oscillates with a period near 1 D/U)",
               group="force coefficients", lower_is_better=None, windowed=True),
        Metric("drag_noise", "-", "std of C_D minus its 5-sample running mean, over the samples "
               "with t >= 2 D/U so far (pressure noise on the square)"),
    )
    #: C_D read at t = 5 s (5 D/U at the defaults, well after the start and 3.5 D before the
    #: far wall, whose approach raises the drag), at the end, and averaged over 3-7 D/U
    readings = (Reading("drag_coefficient_mean"), Reading("drag_coefficient", 5.0),
                Reading("drag_coefficient"), Reading("drag_noise"), Reading("lift_coefficient"))
    headlines = (Reading("drag_noise"),)
    summary = ("drag_coefficient", "drag_coefficient_mean", "drag_noise", "lift_coefficient")
    default_suite = "moving_square"
    has_walls = True
    resolution = ("D", "D_over_dx")

    @property
    def c0(self) -> float:
        return self.c0_over_U * self.U

    @property
    def nu(self) -> float:
        """Kinematic viscosity U D / Re [m^2/s]."""
        return self.U * self.D / self.Re

    def check(self) -> None:
        self.require_spacings("D", 4, whole=True)  # the square is made of lattice cells

    def estimated_particles(self) -> int:
        n = round(self.D / self.dx)
        return int(50 * n * n - n * n)

    def warmup_copy(self) -> "MovingSquare":
        return type(self)(**{**self.params, "D_over_dx": 4.0})

    def _motion_table(self):
        """Time, speed and displacement of the square on a fine grid up to t_end."""
        ts = np.linspace(0.0, max(self.t_end, 1.0) + 1.0, 20001)
        a = GAUSS_A * self.U ** 2 / self.D * np.exp(
            -(ts - GAUSS_B * self.D / self.U) ** 2 / (2.0 * (GAUSS_C * self.D / self.U) ** 2))
        dt = ts[1] - ts[0]
        u = np.concatenate([[0.0], np.cumsum(0.5 * (a[1:] + a[:-1]) * dt)])
        x = np.concatenate([[0.0], np.cumsum(0.5 * (u[1:] + u[:-1]) * dt)])
        return ts, a, u, x

    def wall_motion(self, body: str, t: float):
        if body != "square":
            return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        ts, a, u, x = self._motion
        return float(np.interp(t, ts, x)), 0.0, float(np.interp(t, ts, u)), 0.0, \
            float(np.interp(t, ts, a)), 0.0

    def build(self, eos) -> ParticleState:
        """Fluid on the lattice filling the tank but the square; the tank's walls and the
        square, each ceil(2h/dx) rows thick (the square is solid)."""
        self._motion = self._motion_table()
        D, dx = self.D, self.dx
        lx, ly = 10.0 * D, 5.0 * D
        pos = lattice_rectangle(0.0, 0.0, lx, ly, dx)
        x0, y0 = 1.0 * D, 2.0 * D  # the square's lower left corner
        inside = (pos[0] > x0) & (pos[0] < x0 + D) & (pos[1] > y0) & (pos[1] < y0 + D)
        fluid = np.ascontiguousarray(pos[:, ~inside])
        layers = math.ceil(2.0 * self.h / dx - 1e-9)
        tank = tank_walls(lx, ly, dx, layers, closed=True)
        square = pos[:, inside]
        wall = np.concatenate([tank, square], axis=1)
        body = np.concatenate([np.zeros(tank.shape[1]), np.ones(square.shape[1])])
        walls = WallParticles(wall, body, ("tank", "square"),
                              np.full(wall.shape[1], self.rho0 * dx * dx), self.rho0)
        data = np.zeros((5, fluid.shape[1]))
        data[0:2] = fluid
        data[4] = self.rho0
        self._cd_history: list[float] = []
        self._cd_window: list[float] = []
        return ParticleState(np.ascontiguousarray(data), np.full(fluid.shape[1],
                             self.rho0 * dx * dx), walls)

    def _drag_noise(self, t: float, cd: float) -> float:
        if t >= 2.0 * self.D / self.U:
            self._cd_history.append(cd)
        h = np.array(self._cd_history)
        if h.size < 5:
            return 0.0
        smooth = np.convolve(h, np.ones(5) / 5.0, mode="valid")
        return float(np.std(h[2:-2] - smooth))

    def _drag_mean(self, t: float, cd: float) -> float:
        """Mean of C_D over the samples in 3 D/U <= t <= 7 D/U so far (samples are evenly
        spaced, so the sample mean is the time average); NaN before the window."""
        tau = t * self.U / self.D
        if 3.0 - 1e-9 <= tau <= 7.0 + 1e-9:
            self._cd_window.append(cd)
        return float(np.mean(self._cd_window)) if self._cd_window else float("nan")

    def measure(self, state: ParticleState, t: float, ctx: MeasureContext) -> dict[str, float]:
        q = 0.5 * self.rho0 * self.U ** 2 * self.D
        fx, fy, px, _ = ctx.force("square")
        cd = -fx / q
        return {
            "drag_coefficient": cd, "pressure_drag_coefficient": -px / q,
            "lift_coefficient": fy / q,
            "square_speed": self.wall_motion("square", t)[2],
            "drag_coefficient_mean": self._drag_mean(t, cd),
            "drag_noise": self._drag_noise(t, cd),
        }


@hookimpl
def shiftbench_register_cases():
    return [MovingSquare]
