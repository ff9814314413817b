"""Taylor-Green vortex, 2D, periodic in x and y (Taylor & Green 1937; the SPH setup of
Adami, Hu & Adams, JCP 241 (2013) 292, and PySPH's taylor_green example).

On [0, L)^2 with b = -8 pi^2 nu / L^2 the decaying vortex

    u = -U e^{bt} cos(2 pi x / L) sin(2 pi y / L),   v = U e^{bt} sin(2 pi x / L) cos(2 pi y / L)
    p = -(rho0 U^2 / 4) e^{2bt} (cos(4 pi x / L) + cos(4 pi y / L))

solves the incompressible Navier-Stokes equations exactly. No free surface: shifting is
judged in the bulk, where particles gather along the stagnation lines without it.
"""
from __future__ import annotations

import math

import numpy as np

from shiftbench import hookimpl
from shiftbench.api import (SMOOTHING_RATIO, Case, MeasureContext, Metric, Parameter, ParticleState,
                           Reading)


class TaylorGreen(Case):
    """Decaying periodic vortex with an exact velocity and pressure field."""

    name = "taylor_green"
    description = "Taylor-Green vortex in a periodic box (Re = 100): shifting in the bulk"
    parameters = {
        "dx": Parameter(0.02, "m", "initial particle spacing (L/dx particles per side)",
                        low=0.0, low_open=True),
        "t_end": Parameter(2.0, "s", "end time", low=0.0, low_open=True),
        "L": Parameter(1.0, "m", "box side", low=0.0, low_open=True),
        "U": Parameter(1.0, "m/s", "velocity amplitude", low=0.0, low_open=True),
        "Re": Parameter(100.0, "-", "Reynolds number U L / nu", low=0.0, low_open=True),
        "rho0": Parameter(1.0, "kg/m^3", "reference density", low=0.0, low_open=True),
        "c0": Parameter(10.0, "m/s", "artificial speed of sound (10 U)", low=0.0, low_open=True),
        "h_over_dx": SMOOTHING_RATIO,
        "perturb": Parameter(0.0, "dx", "initial lattice perturbation: uniform in +-perturb dx "
                             "per coordinate", low=0.0, high=0.5),
        "seed": Parameter(0, "-", "seed of the perturbation", low=0),
    }
    sample_dt = 0.02
    #: end of the start-up [s]: the amplitude lost by then is its own metric, and the decay
    #: rate after it is fitted from here on (README, "Start-up")
    startup_end = 0.2
    sample_instants = (startup_end, 1.0)
    #: nu is physical here: a Laplacian that holds on the lattice (README, "Viscous term")
    viscous_term = "morris"
    #: the sum form's error on the disordered lattice was most of the start-up loss
    #: (README, "Pressure force")
    pressure_force = "local_mean"
    default_suite = "taylor_green"
    metrics = (
        Metric("max_speed", "m/s", "max |u| over the particles", "max_speed_exact", "max speed",
               lower_is_better=None),
        Metric("decay_rate", "1/s", "slope of a least-squares fit of ln max|u| against t over "
               "the samples so far (0 until a second sample)", lower_is_better=None),
        Metric("decay_rate_error", "-", "decay_rate / b - 1, b = -8 pi^2 nu / L^2 the exact rate",
               relative=True),
        Metric("amplitude_ratio", "-", "amplitude of the vortex mode in the particle velocities "
               "(least squares, mass-weighted) over U e^{bt}", lower_is_better=None),
        Metric("startup_loss", "-", "1 - amplitude_ratio at the end of the start-up (t = 0.2 s; "
               "before it, at the current sample)", relative=True),
        Metric("decay_rate_after_startup", "1/s", "slope of a least-squares fit of the log of "
               "the mode amplitude against t over the samples from t = 0.2 s (0 until two)",
               lower_is_better=None),
        Metric("decay_rate_after_startup_error", "-", "decay_rate_after_startup / b - 1",
               relative=True),
        Metric("velocity_error_l1", "-", "mean |u - u_exact| / (U e^{bt})", group="velocity error",
               relative=True),
        Metric("velocity_error_linf", "-", "max |u - u_exact| / (U e^{bt})",
               group="velocity error", relative=True),
        Metric("kinetic_energy", "J/m", "sum m |u|^2 / 2", "kinetic_energy_exact",
               "kinetic energy", lower_is_better=None),
        Metric("kinetic_energy_ratio", "-", "kinetic_energy / kinetic_energy_exact",
               lower_is_better=None),
        Metric("pressure_error_l1", "-", "mean |(p - <p>) - (p_exact - <p_exact>)| / "
               "(rho0 U^2 e^{2bt} / 2)", group="pressure error", relative=True),
        Metric("net_momentum", "-", "|sum m u| / (sum m U e^{bt}): momentum the solver did not "
               "conserve (exact: 0; round-off with pressure_force = sum)", relative=True),
        Metric("nn_distance_spread", "-", "std / mean of the nearest-neighbour distances "
               "(0 on the lattice)", group="particle disorder (nearest neighbours)"),
    )
    readings = (
        Reading("decay_rate_error"), Reading("decay_rate_after_startup_error"),
        Reading("startup_loss"), Reading("velocity_error_l1"), Reading("velocity_error_linf"),
        Reading("kinetic_energy_ratio"), Reading("pressure_error_l1"), Reading("net_momentum"),
        Reading("linf_h_gradc"), Reading("mean_h_gradc_interior"), Reading("nn_distance_spread"),
    )
    headlines = (Reading("velocity_error_l1"),)
    summary = ("velocity_error_l1", "startup_loss", "decay_rate_after_startup_error")

    @property
    def nu(self) -> float:
        """Kinematic viscosity U L / Re [m^2/s] (the solver models it, docs/equations.md §4.1)."""
        return self.U * self.L / self.Re

    @property
    def b(self) -> float:
        """Exact decay rate of the velocity, -8 pi^2 nu / L^2 [1/s]."""
        return -8.0 * math.pi ** 2 * self.nu / self.L ** 2

    @property
    def n_side(self) -> int:
        return int(round(self.L / self.dx))

    def check(self) -> None:
        self.require_spacings("L", 10, whole=True)  # the lattice fills the periodic box

    def periodic_box(self):
        return (0.0, 0.0, self.L, self.L)

    def estimated_particles(self) -> int:
        return int(self.n_side ** 2)

    def warmup_copy(self) -> "TaylorGreen":
        return type(self)(**{**self.params, "dx": self.L / 10})

    def exact_velocity(self, x, y, t):
        k, decay = 2.0 * math.pi / self.L, self.U * math.exp(self.b * t)
        return (-decay * np.cos(k * x) * np.sin(k * y), decay * np.sin(k * x) * np.cos(k * y))

    def exact_pressure(self, x, y, t):
        k = 4.0 * math.pi / self.L
        return -0.25 * self.rho0 * self.U ** 2 * math.exp(2.0 * self.b * t) * (
            np.cos(k * x) + np.cos(k * y))

    def build(self, eos) -> ParticleState:
        """Lattice (k + 1/2) dx, optionally perturbed, exact u, v and p; m = rho dx^2."""
        s = (np.arange(self.n_side) + 0.5) * self.dx
        x, y = np.meshgrid(s, s, indexing="xy")
        pos = np.stack([x.ravel(), y.ravel()])
        if self.perturb:
            pos += np.random.default_rng(self.seed).uniform(
                -self.perturb * self.dx, self.perturb * self.dx, pos.shape)
            pos %= self.L
        data = np.empty((5, pos.shape[1]))
        data[0:2] = pos
        data[2], data[3] = self.exact_velocity(pos[0], pos[1], 0.0)
        data[4] = eos.density(self.exact_pressure(pos[0], pos[1], 0.0))
        self._log_speed: list[tuple[float, float]] = []
        self._log_amplitude: list[tuple[float, float]] = []
        self._startup_loss = None
        return ParticleState(np.ascontiguousarray(data), data[4] * self.dx ** 2)

    def _decay_rate(self, t: float, speed: float) -> float:
        self._log_speed.append((t, math.log(speed)))
        if len(self._log_speed) < 2:
            return 0.0
        ts, ls = np.array(self._log_speed).T
        return float(np.polyfit(ts, ls, 1)[0])

    def _amplitude(self, state: ParticleState, t: float) -> dict[str, float]:
        """The vortex mode's amplitude in the particle velocities and what follows from it."""
        x, y, u, v = state.data[0], state.data[1], state.data[2], state.data[3]
        k, m = 2.0 * math.pi / self.L, state.mass
        ex, ey = -np.cos(k * x) * np.sin(k * y), np.sin(k * x) * np.cos(k * y)
        amplitude = float(np.dot(m, u * ex + v * ey) / np.dot(m, ex * ex + ey * ey))
        ratio = amplitude / (self.U * math.exp(self.b * t))
        if self._startup_loss is None and t >= self.startup_end * (1.0 - 1e-9):
            self._startup_loss = 1.0 - ratio
        rate = 0.0
        if t >= self.startup_end * (1.0 - 1e-9) and amplitude > 0.0:
            self._log_amplitude.append((t, math.log(amplitude)))
            if len(self._log_amplitude) >= 2:
                ts, ls = np.array(self._log_amplitude).T
                rate = float(np.polyfit(ts, ls, 1)[0])
        return {"amplitude_ratio": ratio,
                "startup_loss": 1.0 - ratio if self._startup_loss is None else self._startup_loss,
                "decay_rate_after_startup": rate,
                "decay_rate_after_startup_error": rate / self.b - 1.0}

    def measure(self, state: ParticleState, t: float, ctx: MeasureContext) -> dict[str, float]:
        from scipy.spatial import cKDTree
        x, y, u, v = state.data[0], state.data[1], state.data[2], state.data[3]
        ue, ve = self.exact_velocity(x, y, t)
        amp = self.U * math.exp(self.b * t)
        err = np.hypot(u - ue, v - ve) / amp
        speed = float(np.hypot(u, v).max())
        rate = self._decay_rate(t, speed)
        p = ctx.eos.pressure(state.data[4])
        pe = self.exact_pressure(x, y, t)
        perr = np.abs((p - p.mean()) - (pe - pe.mean())).mean() / (
            0.5 * self.rho0 * self.U ** 2 * math.exp(2.0 * self.b * t))
        ek = 0.5 * float(np.dot(state.mass, u * u + v * v))
        ek_exact = 0.25 * self.rho0 * self.U ** 2 * self.L ** 2 * math.exp(2.0 * self.b * t)
        box = self.L * (1.0 + 1e-12)  # positions are wrapped into [0, L)
        dist, _ = cKDTree(np.mod(np.stack([x, y], axis=1), self.L), boxsize=box).query(
            np.mod(np.stack([x, y], axis=1), self.L), k=2)
        nn = dist[:, 1]
        return {
            "max_speed": speed, "max_speed_exact": amp,
            "decay_rate": rate, "decay_rate_error": rate / self.b - 1.0,
            "velocity_error_l1": float(err.mean()), "velocity_error_linf": float(err.max()),
            "kinetic_energy": ek, "kinetic_energy_exact": ek_exact,
            "kinetic_energy_ratio": ek / ek_exact, "pressure_error_l1": float(perr),
            "net_momentum": float(np.hypot(np.dot(state.mass, u), np.dot(state.mass, v))
                                  / (state.mass.sum() * amp)),
            "nn_distance_spread": float(nn.std() / nn.mean()),
            **self._amplitude(state, t),
        }


@hookimpl
def shiftbench_register_cases():
    return [TaylorGreen]
