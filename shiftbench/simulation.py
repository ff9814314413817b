"""The time loop: case + solver + shifter on one particle state, one timed step at a time.

Timing: ``wall_s``/``cpu_s`` cover the time steps (solver + shifting) and nothing else;
``shift_wall_s`` is the shifting part (free-surface detection included, since only shifters
ask for it). Numba compiles in :func:`warm_up` on a tiny copy of the case, untimed. A shifter that enters
the velocity (Shifter.enters) is called by the solver at every right-hand side; its calls are
then ``shift_wall_s`` and the consistent terms it brings are in the solver's rate pass.
"""
from __future__ import annotations

import math
import time

import numpy as np
from numba import njit, prange

from shiftbench.api import Diverged, MeasureContext, ParticleState, ShiftContext, ShiftResult
from shiftbench.neighbors import count_within
from shiftbench.sph.field_correction import taylor_correct
from shiftbench.sph.surface import detect_surface

#: a sample instant counts as reached when closer than this fraction of a step
_REACHED = 1e-6


def reading_instants(case) -> tuple[float, ...]:
    """The instants the case's accuracy table reads (sampled exactly)."""
    return tuple(r.t for r in type(case).readings if r.t is not None)


@njit(cache=True, parallel=True)
def _count_non_finite(a):
    """Number of NaN/Inf entries of a 2D array (one parallel pass, no temporaries)."""
    bad = 0
    for i in prange(a.shape[1]):
        for r in range(a.shape[0]):
            bad += not math.isfinite(a[r, i])
    return bad


#: the rows of ParticleState.data, as a divergence names them
_DATA_ROWS = ("x", "y", "u", "v", "rho")


def describe_non_finite(data: np.ndarray) -> str:
    """Which particle data went non-finite: the quantities (rows of ParticleState.data), how
    many particles, and the first of them with its other values, for a divergence's reason
    (on the failure path only: numpy is fine here)."""
    bad = ~np.isfinite(data)
    names = [_DATA_ROWS[r] if r < len(_DATA_ROWS) else f"row {r}" for r in range(data.shape[0])]
    rows = [names[r] for r in np.flatnonzero(bad.any(axis=1))]
    particles = np.flatnonzero(bad.any(axis=0))
    first = int(particles[0])
    values = ", ".join(f"{names[r]} = {data[r, first]:.4g}" for r in range(data.shape[0]))
    return (f"{'/'.join(rows)} non-finite for {particles.size} of {data.shape[1]} particle(s); "
            f"the first, particle {first}: {values}")


@njit(cache=True, parallel=True)
def _displacement_stats(dr):
    """(non-finite entries, particles moved, max |dr|^2) of a (2, N) displacement."""
    bad = 0
    moved = 0
    most = 0.0
    for i in prange(dr.shape[1]):
        m2 = dr[0, i] * dr[0, i] + dr[1, i] * dr[1, i]
        bad += not math.isfinite(m2)
        moved += m2 > 0.0
        most = max(most, m2)
    return bad, moved, most


@njit(cache=True, parallel=True)
def _entries_changed(a, b):
    """Number of entries where two arrays of one shape differ (no temporaries)."""
    changed = 0
    for i in prange(a.shape[1]):
        for r in range(a.shape[0]):
            changed += a[r, i] != b[r, i]
    return changed


def sample_times(t_end: float, sample_dt: float, instants) -> np.ndarray:
    """0, every sample_dt, the case's instants inside the run, and t_end (sorted, unique)."""
    n = int(math.floor(t_end / sample_dt + 1e-9))
    regular = np.arange(n + 1) * sample_dt
    extra = [t for t in instants if 0.0 < t < t_end]
    times = np.unique(np.round(np.concatenate([regular, extra, [t_end]]), 12))
    return times[times <= t_end]


def checked_state(case, state):
    """The state a case built, checked before any compiled code sees it: data (5, N) and
    mass (N,) finite float64 (made contiguous), masses and densities > 0, N >= 1; a
    ValueError naming the case otherwise (a wrong shape would crash compiled code)."""
    from shiftbench.api import ParticleState
    where = f"{case.name}.build()"
    if not isinstance(state, ParticleState):
        raise ValueError(f"{where} returned {type(state).__name__}, not a ParticleState")
    data, mass = np.asarray(state.data), np.asarray(state.mass)
    if data.ndim != 2 or data.shape[0] != 5 or data.shape[1] < 1:
        raise ValueError(f"{where}: data has shape {data.shape}, expected (5, N) with N >= 1 "
                         "(rows x, y, u, v, rho)")
    if mass.shape != (data.shape[1],):
        raise ValueError(f"{where}: mass has shape {mass.shape}, expected ({data.shape[1]},)")
    for name, a in (("data", data), ("mass", mass)):
        if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
            raise ValueError(f"{where}: {name} holds {a.dtype}, expected float64")
    state.data = np.ascontiguousarray(data, dtype=np.float64)
    state.mass = np.ascontiguousarray(mass, dtype=np.float64)
    if not (np.isfinite(state.data).all() and np.isfinite(state.mass).all()):
        raise ValueError(f"{where}: the initial state holds NaN or Inf")
    if (state.mass <= 0).any() or (state.data[4] <= 0).any():
        raise ValueError(f"{where}: masses and densities must be > 0")
    return state


class Simulation:
    """Case + solver + shifter on one particle state; advance() is one timed step."""

    def __init__(self, case, solver, shifter) -> None:
        self.case, self.solver, self.shifter = case, solver, shifter
        self.eos = solver.equation_of_state(case)
        self.state = checked_state(case, case.build(self.eos))
        solver.setup(case, self.state)
        shifter.setup(case, solver)
        #: the shifter enters the velocity: the solver calls it at every right-hand side
        self.enters_velocity = type(shifter).enters == "velocity"
        self._stage_result, self._stage_moved, self._stage = None, 0, 0
        if self.enters_velocity:
            solver.set_shifting_velocity(self._shifting_velocity)
        self.dt = solver.time_step()
        self.shift_interval = int(solver.shift_interval())
        self.t, self.step = 0.0, 0
        self.wall_s = self.cpu_s = self.shift_wall_s = 0.0
        self.last = None            # last ShiftResult
        self.moved_fraction = 0.0   # share of particles moved in the last step
        self.max_shift = 0.0        # max |dr| of the last step [m]
        self.moved_sum = 0.0        # sum of moved fractions since the last sample
        self.moved_max = 0.0        # their largest
        self.extra_stats: dict[str, list[float]] = {}  # shifter extra: [sum, max] since then
        self.wall_limited_sum = 0.0  # same, of shares the solver's wall guard restricted
        self.steps_since_sample = 0
        self.shift_phases: dict[str, float] = {}  # ShiftContext timers summed over the run
        self.neighbors_2h: list[float] = []       # mean neighbours within 2h, at each sample
        self._before = np.empty_like(self.state.data)  # the state before each shift call
        self._mass0, self._volume0 = self._totals()       # what conservation is measured against

    def context(self, dt: float, state=None, t: float | None = None,
                stage: int = 0) -> ShiftContext:
        """What a shifter sees at the current state (or at a right-hand-side evaluation's
        ``state`` and time ``t``): the solver's neighbour list and the case's h, dx, c0, rho0
        and reference velocity (the one place it is built)."""
        case, state = self.case, self.state if state is None else state
        return ShiftContext(state, self.solver.neighbors(state), h=case.h, dx=case.dx,
                            dt=dt, t=self.t if t is None else t,
                            step=self.step + (1 if stage else 0), c0=case.c0, rho0=case.rho0,
                            u_ref=case.U, surface_detector=detect_surface, stage=stage)

    def _call_shifter(self, state, ctx):
        """shifter.shift(state, ctx), proving it leaves the state alone (a copy before, a
        compare after); returns (result, the guard's wall and CPU seconds)."""
        g0, gc0 = time.perf_counter(), time.process_time()
        if self._before.shape != state.data.shape:  # an inflow changed N
            self._before = np.empty_like(state.data)
        np.copyto(self._before, state.data)
        g1 = time.perf_counter()
        guard_w, guard_c = g1 - g0, time.process_time() - gc0
        res = self.shifter.shift(state, ctx)
        g2, gc2 = time.perf_counter(), time.process_time()
        if state.data.shape != self._before.shape or _entries_changed(state.data, self._before):
            what = "shifting velocity" if self.enters_velocity else "displacement"
            raise ValueError(f"shifter {self.shifter.name} changed the particle state itself "
                             f"(positions, velocities or densities) instead of returning a "
                             f"{what} (docs/shifter-contract.md)")
        if not isinstance(res, ShiftResult):
            raise ValueError(f"shifter {self.shifter.name} returned {type(res).__name__}, not "
                             "a ShiftResult")
        if not isinstance(res.iterations, (int, np.integer)) or isinstance(res.iterations, bool):
            raise ValueError(f"shifter {self.shifter.name} returned iterations = "
                             f"{str(res.iterations)[:40]!r}, expected an int >= 0")
        own, other = (res.velocity, res.displacement) if self.enters_velocity else \
            (res.displacement, res.velocity)
        if other is not None:
            raise ValueError(
                f"shifter {self.shifter.name} enters the {type(self.shifter).enters} and returned "
                f"a {'displacement' if self.enters_velocity else 'velocity'}; it returns "
                f"ShiftResult({'velocity' if self.enters_velocity else 'displacement'}=...) "
                "(Shifter.enters, docs/shifter-contract.md)")
        if own is not None:
            what = "velocity" if self.enters_velocity else "displacement"
            if not isinstance(own, np.ndarray) or own.shape != state.pos.shape:
                raise ValueError(f"shifter {self.shifter.name} returned a {what} of shape "
                                 f"{getattr(own, 'shape', type(own).__name__)}, expected "
                                 f"{state.pos.shape}")
            if not np.issubdtype(own.dtype, np.floating):  # bool, int, complex: a bug
                raise ValueError(f"shifter {self.shifter.name} returned a {what} of dtype "
                                 f"{own.dtype}, expected float64")
        guard_w += time.perf_counter() - g2
        guard_c += time.process_time() - gc2
        return res, guard_w, guard_c

    def _checked_shift(self, vector: np.ndarray, per_step: float) -> tuple[np.ndarray, int, float]:
        """A displacement (per_step 1) or a shifting velocity (per_step dt [s]) as float64,
        with the particles it moves and its largest |dr| over one step [m]; a ValueError for a
        non-finite one or one of a particle spacing or more."""
        vector = np.ascontiguousarray(vector, dtype=np.float64)
        bad, moved, max2 = _displacement_stats(vector)
        what = "shifting velocity" if self.enters_velocity else "displacement"
        if bad:
            raise ValueError(f"shifter {self.shifter.name} returned a non-finite {what}")
        max_shift = math.sqrt(max2) * per_step
        if max_shift >= self.case.dx:  # check-plugin's bound is 0.5 dx; one step, never dx
            self._check_speeds(what)
            raise ValueError(f"shifter {self.shifter.name} moved a particle by "
                             f"{max_shift / self.case.dx:.3g} dx in one step (a shift stays "
                             "below one particle spacing)")
        return vector, moved, max_shift

    def _check_speeds(self, what: str) -> None:
        """Diverged if the state itself left the case's speed bound: a shift of a particle
        spacing or more is then the solver's blow-up showing, not the shifter's fault."""
        speeds = np.sqrt((self.state.data[2:4] ** 2).sum(axis=0))
        fastest = int(np.argmax(speeds))
        if speeds[fastest] > self.case.speed_bound():
            raise Diverged(f"max speed {speeds[fastest]:.3g} m/s exceeds the case's bound "
                           f"{self.case.speed_bound():.3g} m/s at step {self.step} (particle "
                           f"{fastest}), before the {what} of {self.shifter.name} could be "
                           "applied")

    def _shifting_velocity(self, data: np.ndarray, t: float):
        """The solver's source of du at one right-hand-side evaluation (Shifter.enters =
        "velocity"): the shifter called on that stage's state; None for no shift."""
        w0 = time.perf_counter()
        state = self.state
        view = ParticleState(data, state.mass, state.walls)
        self._stage += 1
        ctx = self.context(self._dt, view, t, self._stage)
        res, guard_w, guard_c = self._call_shifter(view, ctx)
        du, moved = None, 0
        if res.velocity is not None:
            du, moved, max_shift = self._checked_shift(res.velocity, self._dt)
            self._stage_max = max(self._stage_max, max_shift)
            if moved:  # the solver's boundary treatment sees du over the step, dr = du dt
                dr = du * self._dt
                limited = self.solver.limit_shift(view, ctx.neighbors, dr)
                if limited:
                    du = dr / self._dt
                self._stage_limited = max(self._stage_limited, limited)
            else:
                du = None  # the equations as without shifting, bit for bit
        self._stage_result, self._stage_moved = res, moved
        for phase, seconds in ctx.timings.items():
            self.shift_phases[phase] = self.shift_phases.get(phase, 0.0) + seconds
        self._guard_w += guard_w
        self._guard_c += guard_c
        self._stage_shift_w += time.perf_counter() - w0 - guard_w
        return du

    def advance(self, dt: float) -> None:
        state = self.state
        w0, c0 = time.perf_counter(), time.process_time()
        self._dt, self._stage, self._stage_max, self._stage_limited = dt, 0, 0.0, 0
        self._guard_w = self._guard_c = self._stage_shift_w = 0.0
        try:
            self.solver.step(state, dt)
        except Diverged as exc:  # inside the step (a stage's neighbour search): say which step
            start = (describe_non_finite(state.data) if _count_non_finite(state.data)
                     else "the step's start state was finite")
            raise Diverged(f"{exc}, within the solver step of step {self.step + 1} (from t = "
                           f"{self.t:.6g} s; {start})") from None
        self.t += dt
        self.step += 1
        if _count_non_finite(state.data):
            raise Diverged(f"non-finite particle data after the solver step of step {self.step} "
                           f"({describe_non_finite(state.data)})")
        w1 = time.perf_counter()
        if self.enters_velocity:  # shifted inside the step, at every right-hand side
            res, moved, max_shift, limited = (self._stage_result or ShiftResult(),
                                              self._stage_moved, self._stage_max,
                                              self._stage_limited)
            shift_w = self._stage_shift_w
        elif self.step % self.shift_interval == 0:
            res, moved, max_shift, limited = self._shift_after_step(dt)
            shift_w = time.perf_counter() - w1 - self._guard_w
        else:  # Solver.shift_interval: no shift after this step
            res, moved, max_shift, limited, shift_w = ShiftResult(), 0, 0.0, 0, 0.0
        w2 = time.perf_counter()
        self.wall_s += w2 - w0 - self._guard_w
        self.shift_wall_s += shift_w
        self.cpu_s += time.process_time() - c0 - self._guard_c
        self.last = res
        self.moved_fraction = moved / state.n
        self.max_shift = max_shift
        self.moved_sum += self.moved_fraction
        self.moved_max = max(self.moved_max, self.moved_fraction)
        for key, value in res.extra.items():
            stat = self.extra_stats.setdefault(key, [0.0, -math.inf])
            stat[0] += value
            stat[1] = max(stat[1], value)
        self.wall_limited_sum += limited / state.n
        self.steps_since_sample += 1

    def _shift_after_step(self, dt: float):
        """The position shift after the step (Shifter.enters = "position"): (result,
        particles moved, largest |dr| [m], particles the solver's wall guard limited)."""
        state = self.state
        ctx = self.context(dt)
        res, self._guard_w, self._guard_c = self._call_shifter(state, ctx)
        moved, max_shift, limited = 0, 0.0, 0
        if res.displacement is not None:
            dr, moved, max_shift = self._checked_shift(res.displacement, 1.0)
            limited = self.solver.limit_shift(state, ctx.neighbors, dr)
            if res.correct_fields:
                taylor_correct(state, ctx, dr)
            state.data[0:2] += dr
            ctx.neighbors.wrap(state.data[0:2])
        for phase, seconds in ctx.timings.items():
            self.shift_phases[phase] = self.shift_phases.get(phase, 0.0) + seconds
        return res, moved, max_shift, limited

    def advance_to(self, target: float, on_step=None) -> None:
        """Step until t = target [s] exactly (the last step is shortened to land on it)."""
        while target - self.t > _REACHED * self.dt:
            t_before = self.t
            self.advance(min(self.dt, target - self.t))
            if on_step is not None:
                on_step(self.t - t_before)
        self.t = float(target)  # snap away round-off so sample times are exact

    def measure_context(self) -> MeasureContext:
        """What the case's measure() gets now: the solver's EOS and the fluid's force on each
        wall body (none for a case without walls)."""
        walls = self.state.walls
        return MeasureContext(self.eos, {} if walls is None else
                              self.solver.body_forces(self.state))

    def _totals(self) -> tuple[float, float]:
        """(mass [kg/m], volume sum m / rho [m^2]) of the fluid particles."""
        mass = self.state.mass
        return float(mass.sum()), float((mass / self.state.data[4]).sum())

    def conservation(self) -> dict[str, float]:
        """Mass, volume and linear momentum of the fluid against the start (every case): what a
        shift that the equations do not know of costs. Momentum is over M U_ref, the case's
        reference velocity; walls and body forces change it, the shift alone should not."""
        mass, volume = self._totals()
        momentum = self.state.data[2:4] @ self.state.mass
        scale = mass * self.case.U if self.case.U else mass
        return {"mass_change": mass / self._mass0 - 1.0,
                "volume_change": volume / self._volume0 - 1.0,
                "momentum_x": float(momentum[0]) / scale, "momentum_y": float(momentum[1]) / scale}

    def diagnostics(self) -> dict[str, float]:
        """Shifter and distribution diagnostics at the current step (a table row's part)."""
        state, h = self.state, self.case.h
        ctx = self.context(self.dt)
        nl, surface = ctx.neighbors, ctx.surface()
        self._sample_surface = surface
        self.neighbors_2h.append(count_within(state.data[0], state.data[1], nl.ptr, nl.idx,
                                              nl.period, 2.0 * h) / state.n)
        hg = h * np.hypot(surface.gradc[0], surface.gradc[1])
        not_fs = ~surface.free_surface
        deep = not_fs & ~surface.near
        res = self.last
        row = {
            "flagged_fraction": self.moved_fraction,
            "flagged_fraction_mean": self.moved_sum / max(self.steps_since_sample, 1),
            "max_shift_over_dx": self.max_shift / self.case.dx,
            # over non-free-surface particles (the NIIPS active set) and over those deeper than 2h
            "linf_h_gradc": _max(hg[not_fs]),
            "linf_h_gradc_interior": _max(hg[deep]),
            "mean_h_gradc_interior": float(hg[deep].mean()) if deep.any() else float("nan"),
            "free_surface_fraction": float(surface.free_surface.mean()),
            **self.conservation(),
            "shift_iterations": res.iterations if res else 0,
            "system_size": res.system_size if res else 0,
            "residual": res.residual if res else 0.0,
        }
        if state.walls is not None:
            row["wall_limited_fraction_mean"] = (self.wall_limited_sum
                                                 / max(self.steps_since_sample, 1))
        row.update(self.solver.diagnostics())
        row["flagged_fraction_max"] = self.moved_max
        if res:
            row.update({f"shift_{k}": float(v) for k, v in res.extra.items()})
        steps = max(self.steps_since_sample, 1)
        for key, (total, most) in self.extra_stats.items():  # over every step, not the sample's
            row[f"shift_{key}_mean"] = total / steps
            row[f"shift_{key}_max"] = most
        self.moved_sum, self.wall_limited_sum, self.steps_since_sample = 0.0, 0.0, 0
        self.moved_max, self.extra_stats = 0.0, {}
        return row

    def snapshot(self) -> dict[str, np.ndarray]:
        """Compact particle picture at the last sample (call after diagnostics())."""
        d, surface = self.state.data, self._sample_surface
        dr = self.last.displacement if self.last is not None else None
        if self.enters_velocity and self.last is not None and self.last.velocity is not None:
            dr = self.last.velocity * self.dt  # the last stage's du over one step [m]
        moved = (dr != 0.0).any(axis=0) if dr is not None else np.zeros(self.state.n, bool)
        out = {"x": d[0].astype(np.float32), "y": d[1].astype(np.float32),
               "speed": np.hypot(d[2], d[3]).astype(np.float32),
               "u": d[2].astype(np.float32), "v": d[3].astype(np.float32),
               "p": np.asarray(self.eos.pressure(d[4]), dtype=np.float32),
               "free_surface": surface.free_surface.copy(), "near_surface": surface.near.copy(),
               "moved": moved}
        if dr is not None:
            out["shift_x"], out["shift_y"] = dr[0].astype(np.float32), dr[1].astype(np.float32)
        if self.state.walls is not None:
            out["wall_x"] = self.state.walls.pos[0].astype(np.float32)
            out["wall_y"] = self.state.walls.pos[1].astype(np.float32)
        return out

    def finite(self) -> bool:
        return bool(np.isfinite(self.state.data).all())


def _max(values: np.ndarray) -> float:
    return float(values.max()) if values.size else float("nan")


def force_columns(forces: dict) -> dict[str, float]:
    """The fluid's force on each wall body [N/m] as table columns: force_x_BODY, force_y_BODY
    (pressure + viscous) and pressure_force_x_BODY, pressure_force_y_BODY."""
    row = {}
    for body, (fx, fy, px, py) in forces.items():
        row.update({f"force_x_{body}": fx, f"force_y_{body}": fy,
                    f"pressure_force_x_{body}": px, f"pressure_force_y_{body}": py})
    return row


def warm_up(case, solver, shifter, steps: int = 3) -> float:
    """Run a few steps (and one sample) on a tiny copy so numba compiles; returns seconds."""
    t0 = time.perf_counter()
    tiny = case.warmup_copy()
    sim = Simulation(tiny, type(solver)(**solver.params), type(shifter)(**shifter.params))
    for _ in range(steps):
        sim.advance(sim.dt)
    tiny.measure(sim.state, sim.t, sim.measure_context())
    sim.diagnostics()
    return time.perf_counter() - t0
