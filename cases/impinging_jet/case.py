"""A plane jet of width B and speed U hitting a flat plate at right angles, against the
free-streamline solution (README.md here; free_streamline.py).

The jet is finite (no inflow or outflow boundaries): a column B wide and L long moving at
-U towards the plate, touching it at t = 0. Its tail reaches the plate at t = L/U; between the
start-up and the tail's arrival the stagnation flow is quasi-steady, and the plate pressure,
its noise and the plate force are averaged over that window.
"""
from __future__ import annotations

import math

import numpy as np

from shiftbench import hookimpl
from shiftbench.api import (SMOOTHING_RATIO, Case, MeasureContext, Metric, Parameter,
                            ParameterError, ParticleState, Reading, WallParticles,
                            resolution_parameters)
from shiftbench.geometry import lattice_rectangle
from shiftbench.probes import WindowMean, shepard_mean
from shiftbench_cases.impinging_jet.free_streamline import pressure_coefficient

#: plate pressure probes: this many, evenly spaced over |x| <= PROBE_REACH B on the plate face
#: (the exact Cp is 3e-4 at 3.5 B: the outer probes see the sheets, whose SPH pressure is not 0)
N_PROBES = 141
PROBE_REACH = 3.5
#: the sheets' thickness is measured in slabs |x -+ SHEET_STATION B| < SHEET_SLAB B / 2
SHEET_STATION = 3.0
SHEET_SLAB = 0.2


class ImpingingJet(Case):
    """2D jet on a flat plate: stagnation pressure, plate profile, force and sheet thickness."""

    name = "impinging_jet"
    description = "plane jet on a flat plate against the free-streamline solution (finite jet)"
    parameters = {
        **resolution_parameters(0.05, "B_over_dx", "particles across the jet"),
        "t_end": Parameter(9.0, "s", "end time (the window's end at the defaults)", low=0.0,
                           low_open=True),
        "B": Parameter(1.0, "m", "jet width", low=0.0, low_open=True),
        "U": Parameter(1.0, "m/s", "jet speed", low=0.0, low_open=True),
        "rho0": Parameter(1000.0, "kg/m^3", "reference density", low=0.0, low_open=True),
        "jet_length_over_B": Parameter(12.0, "-", "length of the jet column over B", low=2.0),
        "plate_half_width_over_B": Parameter(4.0, "-", "the plate spans |x| <= this x B",
                                             low=PROBE_REACH + 0.5),
        "window_start": Parameter(3.0, "B/U", "start of the quasi-steady window", low=0.0),
        "window_end": Parameter(9.0, "B/U", "end of the quasi-steady window (at most the jet "
                                "length minus 2 B: the tail must still be on its way)", low=0.0),
        "c0_over_U": Parameter(10.0, "-", "speed of sound over U (density varies by "
                               "U^2 / 2 c0^2 = 0.5 % at the stagnation point)", low=5.0),
        "alpha": Parameter(0.02, "-", "artificial viscosity alpha of the alpha h c0 term",
                           low=0.0),
        "h_over_dx": SMOOTHING_RATIO,
    }
    #: the free-streamline solution is inviscid: the plate is free-slip
    wall_slip = "free_slip"
    #: a jet in air carries no tension: without the clip the start-up water hammer
    #: (rho0 c0 U = 2 c0/U x rho0 U^2/2) rings back as tension of -5 rho0 U^2/2 in the column,
    #: particles pair and collapse (README here, "Negative pressure")
    negative_pressure = "clip"
    sample_dt = 0.05
    metrics = (
        Metric("stagnation_pressure", "-", "p / (rho0 U^2 / 2) on the plate at x = 0 (Shepard "
               "mean over fluid and wall particles within 2h)", "stagnation_pressure_exact",
               "stagnation pressure", lower_is_better=None),
        Metric("plate_pressure_error_l1", "-", "mean over the probes |<p> - p_exact| / (rho0 "
               "U^2 / 2), <p> the plate pressure averaged over the window so far",
               group="plate pressure error", windowed=True),
        Metric("plate_pressure_error_linf", "-", "max over the probes of the same",
               group="plate pressure error", windowed=True),
        Metric("plate_pressure_noise", "-", "standard deviation of p / (rho0 U^2 / 2) over the "
               "window so far, mean over the probes", windowed=True),
        Metric("plate_force", "N/m", "the fluid's force on the plate towards it, per unit depth "
               "(the runner's wall-body force; free-slip: pressure only)", "plate_force_exact", "plate force", lower_is_better=None,
               smooth=5),
        Metric("plate_force_error", "-", "<F> / (rho0 U^2 B) - 1, <F> the plate force averaged "
               "over the window so far", relative=True, lower_is_better=None, windowed=True),
        Metric("sheet_thickness", "m", "thickness of the two wall sheets at |x| = 3 B (fluid "
               "area in a slab 0.2 B wide over its width, mean of both sides)",
               "sheet_thickness_exact", "sheet thickness", lower_is_better=None),
    )
    readings = (Reading("plate_pressure_error_l1"), Reading("plate_pressure_error_linf"),
                Reading("plate_pressure_noise"), Reading("plate_force_error"),
                Reading("sheet_thickness"))
    headlines = (Reading("plate_pressure_error_l1"),)
    summary = ("plate_pressure_error_l1", "plate_pressure_noise", "plate_force_error")
    default_suite = "impinging_jet"
    has_walls = True
    resolution = ("B", "B_over_dx")

    def __init__(self, **overrides) -> None:
        super().__init__(**overrides)
        tau = self.B / self.U
        self.sample_instants = tuple(s * tau for s in (1.0, self.window_start, 6.0)
                                     if s * tau < self.t_end)

    @property
    def c0(self) -> float:
        return self.c0_over_U * self.U

    @property
    def q(self) -> float:
        """Stagnation pressure rho0 U^2 / 2 [Pa]."""
        return 0.5 * self.rho0 * self.U ** 2

    def check(self) -> None:
        self.require_spacings("B", 4, whole=True)  # jet and plate are lattice cells
        self.require_spacings("plate half width", 0, whole=True,
                              size=self.plate_half_width_over_B * self.B)
        self.require_spacings("jet length", 0, whole=True, size=self.jet_length_over_B * self.B)
        if not self.window_start < self.window_end <= self.jet_length_over_B - 2.0:
            raise ParameterError(f"{self.name}: need window_start < window_end <= "
                                 f"jet_length_over_B - 2 = {self.jet_length_over_B - 2.0:g} B/U; "
                                 f"got {self.window_start:g}, {self.window_end:g}")

    def estimated_particles(self) -> int:
        return int(round(self.B / self.dx) ** 2 * self.jet_length_over_B)

    def warmup_copy(self) -> "ImpingingJet":
        return type(self)(**{**self.params, "B_over_dx": 4.0})

    def build(self, eos) -> ParticleState:
        """The jet column on the lattice, p = 0, v = -U, its front row dx/2 above the plate;
        the plate ceil(2h/dx) rows thick below y = 0."""
        B, dx = self.B, self.dx
        jet = lattice_rectangle(-0.5 * B, 0.0, B, self.jet_length_over_B * B, dx)
        data = np.zeros((5, jet.shape[1]))
        data[0:2] = jet
        data[3] = -self.U
        data[4] = self.rho0
        layers = math.ceil(2.0 * self.h / dx - 1e-9)
        half = self.plate_half_width_over_B * B
        plate = lattice_rectangle(-half, -layers * dx, 2.0 * half, layers * dx, dx)
        walls = WallParticles(plate, np.zeros(plate.shape[1]), ("plate",),
                              np.full(plate.shape[1], self.rho0 * dx * dx), self.rho0)
        self.probe_x = np.linspace(-PROBE_REACH * B, PROBE_REACH * B, N_PROBES)
        self._probes = np.stack([self.probe_x, np.zeros(N_PROBES)])
        self.probe_exact = pressure_coefficient(self.probe_x, B)
        # the window's statistics, in units of B/U (WindowMean counts each sample once)
        self._window_profile = WindowMean(self.window_start, self.window_end, (N_PROBES,))
        self._window_force = WindowMean(self.window_start, self.window_end)
        self._profile = np.full(N_PROBES, np.nan)
        return ParticleState(np.ascontiguousarray(data), np.full(jet.shape[1],
                             self.rho0 * dx * dx), walls)

    def plate_pressure(self, state, eos) -> np.ndarray:
        """p / (rho0 U^2 / 2) at the probes on the plate face (``eos``: the solver's)."""
        p = eos.pressure(state.data[4])
        return shepard_mean(self._probes, state, p, state.walls.p, self.h) / self.q

    def _sheet_thickness(self, state) -> float:
        x, y = state.data[0], state.data[1]
        vol = state.volume
        out = 0.0
        for side in (-1.0, 1.0):
            slab = np.abs(x - side * SHEET_STATION * self.B) < 0.5 * SHEET_SLAB * self.B
            out += float(vol[slab & (y < self.B)].sum()) / (SHEET_SLAB * self.B)
        return 0.5 * out

    def measure(self, state: ParticleState, t: float, ctx: MeasureContext) -> dict[str, float]:
        prof = self._profile = self.plate_pressure(state, ctx.eos)
        force = -ctx.force("plate")[1]
        tau = t * self.U / self.B
        self._window_profile.add(tau, prof)
        self._window_force.add(tau, force)
        exact_force = self.rho0 * self.U ** 2 * self.B
        row = {
            "stagnation_pressure": float(prof[N_PROBES // 2]), "stagnation_pressure_exact": 1.0,
            "plate_force": force, "plate_force_exact": exact_force,
            "sheet_thickness": self._sheet_thickness(state),
            "sheet_thickness_exact": 0.5 * self.B,
        }
        nan = float("nan")
        window = self._window_profile
        if window.n:
            err = np.abs(window.mean - self.probe_exact)
            row.update({"plate_pressure_error_l1": float(err.mean()),
                        "plate_pressure_error_linf": float(err.max()),
                        "plate_pressure_noise": float(window.std.mean()),
                        "plate_force_error": float(self._window_force.mean) / exact_force - 1.0})
        else:
            row.update(dict.fromkeys(("plate_pressure_error_l1", "plate_pressure_error_linf",
                                      "plate_pressure_noise", "plate_force_error"), nan))
        return row

    def snapshot_window(self, t: float) -> tuple[float, float, float, float]:
        """The plate and 1 B beyond its ends, up to 4 B above it: the sheets that fly on
        past the ends (up to 25 B away by t = 9 B/U) would flatten the view to a line."""
        half = (self.plate_half_width_over_B + 1.0) * self.B
        return (-half, half, -0.5 * self.B, 4.0 * self.B)

    def snapshot_fields(self, state: ParticleState, t: float) -> dict[str, np.ndarray]:
        """The probes' x [m], the window's mean and standard deviation of p / (rho0 U^2/2)
        so far (NaN before the window) and the instantaneous profile, for the figures."""
        window = self._window_profile
        return {"plate_x": self.probe_x.astype(np.float32),
                "plate_pressure_mean": window.mean.astype(np.float32),
                "plate_pressure_std": window.std.astype(np.float32),
                "plate_pressure": self._profile.astype(np.float32)}  # measure()'s, same sample

    @classmethod
    def report_figures(cls, report) -> list[str]:
        """The window-mean plate pressure of every method against the exact profile, one
        panel per resolution, with the noise as a band."""
        from shiftbench_cases.impinging_jet.figures import plate_profile_figure
        return plate_profile_figure(report)


@hookimpl
def shiftbench_register_cases():
    return [ImpingingJet]
