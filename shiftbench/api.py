"""The public contract of shiftbench: Shifter, Case and Solver base classes.

A plugin subclasses one of these, declares its parameters in a class-level
``parameters`` dict and is advertised through a ``shiftbench_register_*`` hook.
Particle data is structure-of-arrays: ``state.data`` is a (5, N) float64 array
whose rows are x, y, u, v, rho (SI units: m, m/s, kg/m^3); vectors handed to
and returned by plugins are (2, N) arrays (row 0 = x component).
"""
from __future__ import annotations

import contextlib
import math
import time
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

#: the version of what a plugin sees (this module, the hooks, the contracts in
#: docs/shifter-contract.md and docs/case-contract.md); CHANGELOG.md lists every change. A
#: removed or renamed name keeps working, with a DeprecationWarning naming its replacement, for
#: one minor version (docs/shifter-contract.md, "Versions and deprecations")
API_VERSION = "0.2"


def deprecated(old: str, new: str, since: str = "0.2", removed: str = "0.3") -> None:
    """Warn that ``old`` (a name of the 0.1 contract) is deprecated in favour of ``new``."""
    import warnings
    warnings.warn(f"{old} is deprecated since shiftbench API {since} and goes in {removed}: "
                  f"{new}", DeprecationWarning, stacklevel=3)


__all__ = ["API_VERSION", 
    "Parameter", "ParameterError", "Diverged", "Component", "ParticleState", "WallParticles",
    "ShiftContext", "MeasureContext", "SUPPORTS", "FREE_SURFACE_TREATMENTS", "SHIFT_ENTRIES", "READING_STATISTICS",
    "ShiftResult", "Shifter", "Case", "Solver", "Metric", "Reading", "Reference", "Comparison",
]


class ParameterError(ValueError):
    """A parameter value or name that cannot be accepted (message is one line)."""


class Diverged(FloatingPointError):
    """The particle state became unusable (non-finite or collapsed); the run is 'diverged'."""


_BOOL_WORDS = {"true": True, "1": True, "yes": True, "on": True,
               "false": False, "0": False, "no": False, "off": False}


@dataclass(frozen=True)
class Parameter:
    """A declared plugin parameter: default value, unit and a one-line doc.

    The type is the type of ``default`` (float, int, bool or str). ``choices``
    restricts a str parameter; ``low``/``high`` bound a number (``low_open``
    makes the lower bound strict, e.g. a spacing that must be > 0).
    """

    default: Any
    unit: str = "-"
    doc: str = ""
    choices: tuple = ()
    low: float | None = None
    high: float | None = None
    low_open: bool = False

    @property
    def type(self) -> type:
        return type(self.default)

    def convert(self, name: str, value: Any) -> Any:
        """Return ``value`` (a string from the command line or a Python value) as this type."""
        kind = self.type
        try:
            # a bool is no number and a number no bool (TOML true is not 1.0, 0.5 is not True)
            if kind is bool:
                if isinstance(value, str):
                    value = _BOOL_WORDS[value.strip().lower()]
                elif not isinstance(value, (bool, np.bool_)):
                    raise TypeError
                value = bool(value)
            elif kind is int:
                if isinstance(value, (bool, np.bool_)):
                    raise TypeError
                if isinstance(value, str):
                    value = float(value.strip()) if "." in value or "e" in value.lower() else int(value)
                if isinstance(value, float) and not value.is_integer():
                    raise ValueError
                value = int(value)
            elif kind is float:
                if isinstance(value, (bool, np.bool_)):
                    raise TypeError
                value = float(value)
                if not math.isfinite(value):
                    raise ValueError
            else:
                if not isinstance(value, str):
                    raise TypeError
                value = str(value)
        except (ValueError, KeyError, TypeError):
            raise ParameterError(
                f"parameter '{name}' expects {kind.__name__}, got {value!r}") from None
        if self.choices and value not in self.choices:
            raise ParameterError(
                f"parameter '{name}' must be one of {', '.join(map(str, self.choices))}; got {value!r}")
        if self.low is not None and (value < self.low or (self.low_open and value == self.low)):
            op = ">" if self.low_open else ">="
            raise ParameterError(f"parameter '{name}' must be {op} {self.low:g}; got {value!r}")
        if self.high is not None and value > self.high:
            raise ParameterError(f"parameter '{name}' must be <= {self.high:g}; got {value!r}")
        return value

    def describe(self) -> str:
        extra = f" (one of {', '.join(map(str, self.choices))})" if self.choices else ""
        return f"{self.default!r} [{self.unit}] {self.doc}{extra}"


class Component:
    """Common base: a named plugin object with declared parameters.

    ``Cls(**overrides)`` checks every override against the declaration and sets
    each parameter as an attribute (``self.cfl``) and in ``self.params``.
    """

    name: ClassVar[str] = ""
    description: ClassVar[str] = ""
    parameters: ClassVar[dict[str, Parameter]] = {}

    def __init__(self, **overrides: Any) -> None:
        unknown = sorted(set(overrides) - set(self.parameters))
        if unknown:
            known = ", ".join(sorted(self.parameters)) or "none"
            raise ParameterError(
                f"{self.name} has no parameter '{unknown[0]}' (known: {known})")
        #: the parameters given explicitly (the others hold their defaults)
        self.given: frozenset[str] = frozenset(overrides)
        self.params: dict[str, Any] = {}
        for key, spec in self.parameters.items():
            value = spec.convert(f"{self.name}.{key}", overrides.get(key, spec.default))
            self.params[key] = value
            setattr(self, key, value)

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        for key in cls.parameters:
            if not key.isidentifier() or callable(getattr(cls, key, None)):
                raise TypeError(f"{cls.__name__}: parameter name '{key}' is not usable")

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.params.items())
        return f"{type(self).__name__}({args})"


@dataclass
class WallParticles:
    """Solid walls as fixed dummy particles (Adami, Hu & Adams, JCP 231 (2012) 7057;
    docs/equations.md §9), kept apart from the fluid so that fluid-only code never sees them.

    ``pos0`` (2, Nw) [m] the positions at t = 0; ``body`` (Nw,) the index of each particle's
    body in ``bodies`` (names, e.g. "tank", "square"); ``mass`` [kg/m] = rho0 dx^2 with
    ``rho0`` the fluid's reference density [kg/m^3]. A body
    moves rigidly as the case's ``wall_motion`` prescribes. ``vol`` = mass / rho0 [m^2] is a
    wall particle's volume in every kernel sum: fixed, as the lattice cell it fills (a volume
    that followed the extrapolated density made a fluid at rest next to a wall feel a
    spurious grad C of about 1 %, which the shifters turned into motion). The solver keeps
    the rest up to date at every right-hand side: ``pos``, ``vel`` (the prescribed wall
    velocity), and the values extrapolated from the fluid: ``p`` [Pa], ``rho`` (from p by
    the inverse EOS) and ``vvisc`` (2, Nw), the velocity the viscous term sees.
    """

    pos0: np.ndarray
    body: np.ndarray
    bodies: tuple
    mass: np.ndarray

    rho0: float = 1.0

    def __post_init__(self) -> None:
        self.pos0 = np.ascontiguousarray(self.pos0, dtype=np.float64)
        self.body = np.ascontiguousarray(self.body, dtype=np.int64)
        self.mass = np.ascontiguousarray(self.mass, dtype=np.float64)
        n = self.pos0.shape[1]
        if self.body.shape != (n,) or self.mass.shape != (n,):
            raise ValueError("walls: pos0 (2, Nw), body (Nw,) and mass (Nw,) must agree")
        self.pos = self.pos0.copy()
        self.vel = np.zeros((2, n))
        self.p = np.zeros(n)
        self.rho = np.full(n, float(self.rho0))
        self.vol = self.mass / self.rho0
        self.vvisc = np.zeros((2, n))

    @property
    def n(self) -> int:
        return self.mass.shape[0]

    @property
    def force(self) -> dict:
        """Deprecated (API 0.1): the fluid's force on each body at the last sample; use
        ``ctx.force(body)`` of the MeasureContext measure() gets."""
        deprecated("WallParticles.force", "use ctx.forces / ctx.force(body) in "
                   "Case.measure(state, t, ctx)")
        return dict(getattr(self, "_forces", {}))

    def copy(self) -> "WallParticles":
        out = WallParticles(self.pos0, self.body, self.bodies, self.mass, self.rho0)
        for name in ("pos", "vel", "p", "rho", "vvisc"):
            getattr(out, name)[...] = getattr(self, name)
        return out


@dataclass
class ParticleState:
    """Fluid particles as structure of arrays, and the walls if the case has any.

    ``data`` rows: x [m], y [m], u [m/s], v [m/s], rho [kg/m^3]; ``mass`` [kg/m] (2D);
    ``walls``: :class:`WallParticles` or None. Everything a shifter returns is about the
    fluid rows only: walls are never integrated and never shifted.
    """

    data: np.ndarray
    mass: np.ndarray
    walls: WallParticles | None = None

    @property
    def n(self) -> int:
        return self.mass.shape[0]

    @property
    def pos(self) -> np.ndarray:
        return self.data[0:2]

    @property
    def vel(self) -> np.ndarray:
        return self.data[2:4]

    @property
    def rho(self) -> np.ndarray:
        return self.data[4]

    @property
    def volume(self) -> np.ndarray:
        """V_i = m_i / rho_i [m^2]."""
        return self.mass / self.data[4]

    def copy(self) -> "ParticleState":
        return ParticleState(self.data.copy(), self.mass.copy(),
                             None if self.walls is None else self.walls.copy())


@dataclass
class ShiftResult:
    """What a shifter returns for one call (one time step).

    ``displacement`` is (2, N) [m] or None for "no shift" (a shifter that enters the
    velocity returns ``velocity`` (2, N) [m/s] instead). ``flagged`` marks the
    particles the method worked on (for L-NIIPS: the linear-system set); the
    runner's ``flagged_fraction`` is the share actually moved, the same for all.
    """

    displacement: np.ndarray | None = None
    flagged: np.ndarray | None = None
    iterations: int = 0
    system_size: int = 0
    residual: float = 0.0
    extra: dict[str, float] = field(default_factory=dict)
    #: apply the core's first-order Taylor correction of u, v, rho (docs/equations.md §4.5)
    correct_fields: bool = False
    #: the shifting velocity du (2, N) [m/s] of a shifter that enters the velocity
    #: (Shifter.enters = "velocity"; None for "no shift"); such a shifter leaves
    #: ``displacement`` None
    velocity: np.ndarray | None = None


@dataclass(frozen=True)
class Pairs:
    """Every neighbour of every fluid particle within the kernel support 2h, one entry per
    ordered pair (i, j), as flat arrays: ``i`` the fluid particle; ``j`` the neighbour's
    index (into the fluid arrays, or into ``state.walls`` where ``wall``); ``rx``, ``ry`` =
    x_i - x_j [m] with the minimum image in a periodic box; ``r`` [m]; ``vol`` the
    neighbour's volume V_j [m^2]. A kernel sum over ``pairs`` includes the walls and the
    periodic images, so a shifter that sums over it is right on every case."""

    i: np.ndarray
    j: np.ndarray
    rx: np.ndarray
    ry: np.ndarray
    r: np.ndarray
    vol: np.ndarray
    wall: np.ndarray

    def sum(self, values: np.ndarray, n: int) -> np.ndarray:
        """sum_j values over each fluid particle's pairs: (n,) from (P,), or (k, n) from (k, P)."""
        values = np.asarray(values, dtype=float)
        if values.ndim == 1:
            return np.bincount(self.i, weights=values, minlength=n)
        return np.stack([np.bincount(self.i, weights=v, minlength=n) for v in values])


def _pair_geometry(state: ParticleState, nl, reach: float) -> Pairs:
    """The :class:`Pairs` of a neighbour list (numpy; once per step, on first use)."""
    x, y = state.pos
    groups = [(nl.ptr, nl.idx, x, y, state.volume, False)]
    if state.walls is not None and nl.wall_ptr is not None:
        w = state.walls
        groups.append((nl.wall_ptr, nl.wall_idx, w.pos[0], w.pos[1], w.vol, True))
    parts = []
    for ptr, idx, xs, ys, vols, wall in groups:
        i = np.repeat(np.arange(state.n), np.diff(ptr))
        j = np.asarray(idx[:ptr[-1]])
        d = [x[i] - xs[j], y[i] - ys[j]]
        if nl.period is not None:
            for a in (0, 1):
                if nl.period[a] > 0:
                    d[a] -= nl.period[a] * np.rint(d[a] * nl.period[2 + a])
        r = np.hypot(d[0], d[1])
        keep = r < reach
        parts.append((i[keep], j[keep], d[0][keep], d[1][keep], r[keep], vols[j[keep]],
                      np.full(int(keep.sum()), wall)))
    return Pairs(*(np.concatenate(column) for column in zip(*parts)))


class ShiftContext:
    """What a shifter sees besides the state: geometry, time step and core kernel sums.

    The expensive quantities (free-surface mask, normals, lambda, grad C,
    renormalisation matrices) are computed once per step, on first access.
    """

    def __init__(self, state: ParticleState, neighbors, *, h: float, dx: float,
                 dt: float, t: float, step: int, c0: float, rho0: float, u_ref: float,
                 surface_detector=None, stage: int = 0) -> None:
        self.state, self.neighbors = state, neighbors
        #: detect(state, neighbors, h, method) -> SurfaceInfo, given by whoever builds the
        #: context (the simulation: shiftbench.sph.surface.detect_surface), so that the
        #: contract does not depend on the solver layer
        self.surface_detector = surface_detector
        self.h, self.dx, self.dt, self.t, self.step = h, dx, dt, t, step
        #: the right-hand-side evaluation within the step (1 to 4 with RK4) for a shifter that
        #: enters the velocity; 0 for one called after the step
        self.stage = stage
        self.c0, self.rho0, self.u_ref = c0, rho0, u_ref
        self._surface: dict = {}
        self._pairs: Pairs | None = None
        #: seconds per named phase of this step's shifting (summed per run by the runner)
        self.timings: dict[str, float] = {}

    @contextlib.contextmanager
    def timer(self, phase: str):
        """``with ctx.timer("assembly"): ...`` adds the block's wall time to ``timings``."""
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.timings[phase] = self.timings.get(phase, 0.0) + time.perf_counter() - t0

    @property
    def wall(self) -> np.ndarray:
        """Deprecated (API 0.1): bool (N,) particles that must never move; walls are never in
        the fluid state (they are ``state.walls``), so it is all False."""
        deprecated("ShiftContext.wall", "wall particles are state.walls, never in the fluid "
                   "rows a shifter moves (this mask is all False)")
        return np.zeros(self.state.n, np.bool_)

    def pairs(self) -> Pairs:
        """Every fluid particle's neighbours within 2h with their pair geometry, walls and
        periodic images included (:class:`Pairs`; numpy, built once per step on first use)."""
        if self._pairs is None:
            from shiftbench.kernels import SUPPORT
            self._pairs = _pair_geometry(self.state, self.neighbors, SUPPORT * self.h)
        return self._pairs

    def surface(self, method: str = "marrone"):
        """:class:`shiftbench.sph.surface.SurfaceInfo` at the current positions.

        ``method`` is ``"marrone"`` (lambda + scan region) or ``"lambda"`` (lambda only).
        """
        if method not in self._surface:
            if self.surface_detector is None:
                raise RuntimeError("this ShiftContext was built without a surface detector "
                                   "(surface_detector=shiftbench.sph.surface.detect_surface)")
            with self.timer("surface_detection"):
                self._surface[method] = self.surface_detector(self.state, self.neighbors,
                                                              self.h, method)
        return self._surface[method]


#: what a shifter may declare it handles besides open, fluid-only domains
SUPPORTS = ("periodic", "walls")

#: what a shifting law does at a free surface (Shifter.free_surface_treatment, recorded in every summary
#: row as ``free_surface_treatment``): "none" (the law as in the bulk), "tangential" (the
#: normal component removed on surface particles, and near them if the law says so), "taper"
#: (the shift scaled down with the particle's support deficit, e.g. on div r), "excluded"
#: (surface particles not shifted)
FREE_SURFACE_TREATMENTS = ("none", "tangential", "taper", "excluded")

#: where a shifter enters the scheme (Shifter.enters): "position" (a displacement after each
#: step, the equations unaware of it) or "velocity" (a shifting velocity du at every
#: right-hand-side evaluation: dr/dt = u + du, with the solver's consistent terms;
#: docs/shifter-contract.md, docs/equations.md §4.8)
SHIFT_ENTRIES = ("position", "velocity")


class Shifter(Component):
    """A particle-shifting method. The defaults mean "no shift" (docs/equations.md §4.4).

    Override :meth:`shift`; it is called once per time step after the full RK4
    step, on positions only. Return a :class:`ShiftResult`.
    """

    #: what the method handles besides an open, fluid-only domain: "periodic" (its pair
    #: vectors take the minimum image across a periodic seam) and "walls" (wall particles
    #: enter its sums). Sums over ctx.pairs() or ctx.surface() do both. A shifter that
    #: declares neither runs on open fluid-only cases only (docs/shifter-contract.md)
    supports: ClassVar[tuple[str, ...]] = ()
    #: what the law does at a free surface, one of FREE_SURFACE_TREATMENTS; a law whose
    #: treatment is a parameter also overrides :meth:`surface_treatment`
    free_surface_treatment: ClassVar[str] = "none"
    #: the shift is the same when a uniform velocity is added to every particle (False for a
    #: law whose coefficient uses |u| or U_max: Fickian, Xu); the conformance suite checks it
    frame_invariant: ClassVar[bool] = True
    #: where the shift enters, one of SHIFT_ENTRIES: "position" (shift() once per step, after
    #: it, returns a displacement) or "velocity" (shift() at every right-hand-side evaluation
    #: of the solver, returns the shifting velocity du; the solver adds u + du to dr/dt and
    #: the consistent terms to the continuity and momentum equations)
    enters: ClassVar[str] = "position"

    @classmethod
    def declaration_error(cls) -> str | None:
        """Why the class's declarations cannot be used (one line), or None; checked when the
        registry loads the plugin, so that a typo is an error, not a silent refusal."""
        supports = cls.supports
        if isinstance(supports, str) or not isinstance(supports, (tuple, list, frozenset, set)):
            return (f"Shifter.supports must be a tuple of words, got {supports!r} "
                    f"(known: {', '.join(SUPPORTS)})")
        unknown = [w for w in supports if w not in SUPPORTS]
        if unknown:
            return (f"Shifter.supports has unknown word {unknown[0]!r} "
                    f"(known: {', '.join(SUPPORTS)})")
        if cls.free_surface_treatment not in FREE_SURFACE_TREATMENTS:
            return (f"Shifter.free_surface_treatment {cls.free_surface_treatment!r} is not a "
                    "known treatment "
                    f"(known: {', '.join(FREE_SURFACE_TREATMENTS)})")
        if not isinstance(cls.frame_invariant, bool):
            return f"Shifter.frame_invariant must be True or False, got {cls.frame_invariant!r}"
        if cls.enters not in SHIFT_ENTRIES:
            return (f"Shifter.enters {cls.enters!r} is not a known entry "
                    f"(known: {', '.join(SHIFT_ENTRIES)})")
        return None

    def surface_treatment(self) -> str:
        """This configuration's free-surface treatment (one of FREE_SURFACE_TREATMENTS)."""
        return self.free_surface_treatment

    def setup(self, case: "Case", solver: "Solver") -> None:
        """Called once per run before the first step (allocate work arrays here)."""

    def shift(self, state: ParticleState, ctx: ShiftContext) -> ShiftResult:
        return ShiftResult()

    def shift_cap(self) -> float | None:
        """The largest shift per step this configuration allows [dx] (drawn over the largest
        shift in the reports); None without a cap."""
        return None


@dataclass(frozen=True)
class Metric:
    """A quantity a case measures: one column of ``timeseries.parquet``.

    ``exact`` names the column holding the exact (or reference) value, drawn in the same
    axes; ``group`` names the time-series figure the metric is drawn in (metrics of one
    group share a figure and should share a unit); ``relative`` marks a fraction shown in
    per cent; ``lower_is_better`` is None for quantities without a direction (a semi-axis);
    ``windowed`` marks an average over a time window, NaN before the window begins;
    ``smooth`` (samples) marks a noisy signal, drawn raw and light with its running mean.
    """

    name: str
    unit: str = "-"
    doc: str = ""
    exact: str | None = None
    group: str | None = None
    relative: bool = False
    lower_is_better: bool | None = True
    windowed: bool = False
    #: a noisy signal: the figures draw it light and a running mean over this many samples
    smooth: int | None = None
    #: a summary column holding each run's bound on this metric (e.g. its shifter's cap),
    #: drawn dashed in the method's colour
    limit: str | None = None


@dataclass(frozen=True)
class Reading:
    """A column of the accuracy table: ``metric`` read at time ``t`` [s].

    ``t = None`` reads the last sample of a completed run (its t_end); a float is an
    instant the runner samples exactly, and a run that stops before it leaves the cell empty.
    ``over``: ``instant`` (the value at t), or a statistic of the metric over the run from
    its start to t (to t_end for None): ``rms`` (time-weighted root mean square, the
    trapezoidal rule over the samples) or ``max`` (largest magnitude) — a measure that does
    not hang on one instant of an oscillating error.
    """

    metric: str
    t: float | None = None
    over: str = "instant"

    def __post_init__(self):
        if self.over not in READING_STATISTICS:
            raise ValueError(f"Reading({self.metric!r}).over = {self.over!r}: expected one of "
                             f"{', '.join(READING_STATISTICS)}")

    @property
    def key(self) -> str:
        """The accuracy-table column: metric[_over][@t]."""
        name = self.metric if self.over == "instant" else f"{self.metric}_{self.over}"
        return name if self.t is None else f"{name}@{self.t:g}"

    @property
    def label(self) -> str:
        """As a table header shows it: 'metric @ 15.687 s', 'metric RMS to 20 s'."""
        if self.over == "instant":
            return f"{self.metric} @ {'end' if self.t is None else f'{self.t:g} s'}"
        to = "the end" if self.t is None else f"{self.t:g} s"
        return f"{self.metric} {'RMS' if self.over == 'rms' else 'max |.|'} to {to}"


#: what a Reading takes of its metric: the value at an instant, or a statistic up to it
READING_STATISTICS = ("instant", "rms", "max")


@dataclass(frozen=True)
class Comparison:
    """A declared comparison with a reference method at the same dx, e.g. dissipation
    improvement: ``1 - |m| / |m_reference|`` of ``reading`` (a column ``name`` of the
    accuracy table; positive = smaller magnitude than the reference)."""

    name: str
    reading: Reading
    reference: str
    doc: str = ""


@dataclass(frozen=True)
class Reference:
    """Published values for one method, shown as a row beside the measured ones.

    ``values`` maps accuracy-table keys (``Reading.key``, a comparison name,
    ``flagged_mean`` or ``relative_cpu``) to a number or to a text such as "< 7 %".
    """

    label: str
    source: str
    values: dict[str, float | str]
    shifter: str | None = None
    dx: float | None = None


@dataclass(frozen=True)
class MeasureContext:
    """What a case's measure() may use besides the particles, given at every sample.

    ``eos``: the solver's equation of state (vectorised ``pressure(rho)`` [Pa],
    ``density(p)``, ``energy(rho)`` [J/kg]); ``forces``: the fluid's force on each wall body
    at this instant, {body: (F_x, F_y, F_x pressure, F_y pressure)} [N/m] ({} without walls).
    """

    eos: Any
    forces: dict = field(default_factory=dict)

    def force(self, body: str) -> tuple[float, float, float, float]:
        """(F_x, F_y, F_x pressure, F_y pressure) [N/m] on ``body``; zeros if it has none."""
        return self.forces.get(body, (0.0, 0.0, 0.0, 0.0))


#: h / dx, the smoothing length over the particle spacing: the parameter every built-in case
#: declares under the name ``h_over_dx`` (Case.h reads it)
SMOOTHING_RATIO = Parameter(1.5, "-", "smoothing length over spacing", low=1.0, high=3.0)


def resolution_parameters(dx: float, per_dx: str, meaning: str) -> dict[str, Parameter]:
    """The two parameters of a case with ``resolution = (length, per_dx)``: the spacing
    ``dx`` [m] (default ``dx``) and ``per_dx``, the resolution in the case's own length
    (``meaning``, e.g. "particles per column height"), which sets dx when > 0."""
    return {"dx": Parameter(dx, "m", f"particle spacing (ignored if {per_dx} > 0)", low=0.0,
                            low_open=True),
            per_dx: Parameter(0.0, "-", f"resolution as {meaning}; 0: use dx", low=0.0)}


class Case(Component):
    """A test case: initial state, body force, exact solution and what it measures.

    Must declare float parameters ``dx`` [m] and ``t_end`` [s] and provide ``c0`` [m/s],
    ``rho0`` [kg/m^3] and ``U`` [m/s] (reference velocity) as parameters or attributes;
    ``h`` [m] defaults to ``h_over_dx * dx`` (h_over_dx = 1.5 unless declared).

    Only :meth:`build` and :meth:`measure` are required. The declarations below say how a
    run is summarised and reported (docs/case-contract.md explains each); a case that declares
    nothing still gets a run line and a report with every numeric metric against t.
    """

    #: the columns measure() returns, with units and meaning (undeclared ones are reported plainly)
    metrics: ClassVar[tuple[Metric, ...]] = ()
    #: the accuracy table's columns; empty: every numeric metric at the end of the run
    readings: ClassVar[tuple[Reading, ...]] = ()
    #: the one to three readings that judge a shifting method on this case, for the
    #: scorecard (each a declared metric with a direction: ranked by magnitude where lower is
    #: better); empty: the case is left out of the scorecard
    headlines: ClassVar[tuple[Reading, ...]] = ()
    #: the readings ``shiftbench run`` prints after each run (metric names; default the first 3)
    summary: ClassVar[tuple[str, ...]] = ()
    #: comparisons with a reference method, added as columns of the accuracy table
    comparisons: ClassVar[tuple[Comparison, ...]] = ()
    #: literature values, shown as rows beside the measured ones (with their citations)
    references: ClassVar[tuple[Reference, ...]] = ()
    #: instants [s] sampled exactly when inside the run (besides every sample_dt and the
    #: readings' instants); particle snapshots are kept at these and at t_end
    sample_instants: ClassVar[tuple[float, ...]] = ()
    #: default sampling interval [s] of the time series (``--sample-dt`` overrides it)
    sample_dt: ClassVar[float] = 0.05
    #: the case's main suite (a file suites/NAME.toml beside the case module); `suite all` runs it
    default_suite: ClassVar[str | None] = None
    c0: float
    rho0: float
    U: float
    #: physical kinematic viscosity [m^2/s] the solver must model; None: the solver's own
    #: (artificial) viscosity
    nu: float | None = None
    #: the case's own artificial viscosity coefficient for the solver's alpha h c0 term (a
    #: parameter or attribute; None: the solver's ``alpha``); ignored where nu is set
    alpha: float | None = None
    #: the viscous term that models nu (docs/equations.md §4.1): "delta_sph" (alpha h c0 on
    #: all pairs: the artificial viscosity, default) or "morris" (a laminar Laplacian, for a
    #: physical viscosity); `wcsph.viscosity` overrides it
    viscous_term: ClassVar[str] = "delta_sph"
    #: the pressure force (docs/equations.md §4.6): "sum" ((p_i + p_j) grad W, delta-SPH,
    #: default) or "local_mean" (the neighbours' mean pressure taken off first, Basa et al.
    #: 2009: no zeroth-order error where the particles are disordered, momentum not exactly
    #: conserved); `wcsph.pressure_force` overrides it
    pressure_force: ClassVar[str] = "sum"
    #: the wall condition of the viscous term (docs/equations.md §9): "no_slip" or "free_slip"
    wall_slip: ClassVar[str] = "no_slip"
    #: the case has solid walls (build() returns state.walls); a shifter must declare
    #: "walls" in Shifter.supports to run on it (checked before anything is built)
    has_walls: ClassVar[bool] = False
    #: negative pressures in the momentum equation (docs/equations.md §4.2): "keep" (default)
    #: or "clip" (set to 0: for flows in air that cannot carry tension); `wcsph.negative_pressure`
    #: overrides it
    negative_pressure: ClassVar[str] = "keep"
    #: (length, per_dx): the resolution in the case's own length scale, e.g. ("H",
    #: "H_over_dx"): a parameter per_dx > 0 sets dx = length / per_dx (0 leaves dx as given)
    resolution: ClassVar[tuple[str, str] | None] = None

    def __init__(self, **overrides: Any) -> None:
        super().__init__(**overrides)
        if self.resolution is not None:
            length, per_dx = self.resolution
            if getattr(self, per_dx) > 0:
                self.dx = self.params["dx"] = getattr(self, length) / getattr(self, per_dx)

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "h" in cls.parameters and isinstance(getattr(cls, "h", None), property):
            cls.h = None  # a declared parameter h replaces the default property
        if "measure" in cls.__dict__ and _positional_count(cls.__dict__["measure"]) == 3:
            cls.measure = _measure_with_context(cls.__dict__["measure"])

    def require_spacings(self, length: str, at_least: float, whole: bool = False,
                         size: float | None = None) -> None:
        """Raise ParameterError unless ``length`` (a parameter's name, or a label for
        ``size`` [m]) holds at least ``at_least`` particle spacings and, with ``whole``, a
        whole number of them (a box or a body made of lattice cells)."""
        size = getattr(self, length) if size is None else size
        n = size / self.dx
        if n < at_least:
            raise ParameterError(f"dx = {self.dx:g} m is too coarse for {self.name}: need "
                                 f"{length}/dx >= {at_least:g} (dx <= {size / at_least:g} m)")
        if whole and abs(n - round(n)) > 1e-9 * max(n, 1.0):
            raise ParameterError(f"{self.name}: {length} / dx = {n:g} must be a whole number "
                                 "(the lattice must fill it)")

    @property
    def h(self) -> float:
        """Smoothing length [m]."""
        return getattr(self, "h_over_dx", 1.5) * self.dx

    def check(self) -> None:
        """Raise ParameterError if the parameters cannot make a valid case."""

    def build(self, eos) -> ParticleState:
        """The initial particles; ``eos`` is the solver's equation of state."""
        raise NotImplementedError

    def add_body_force(self, pos: np.ndarray, acc: np.ndarray) -> None:
        """Add the body acceleration [m/s^2] at positions pos (2, N) to acc (2, N) in place;
        default none. Called once per right-hand side: keep it free of large temporaries."""

    def measure(self, state: ParticleState, t: float, ctx: "MeasureContext") -> dict[str, float]:
        """Metrics of the state at time t, one table row's worth; ``ctx`` holds what they
        need besides the state (the solver's equation of state, the forces on the walls)."""
        return {}

    def warmup_copy(self) -> "Case":
        """A tiny instance of this case used to compile numba code before timing."""
        return self

    def estimated_particles(self) -> int | None:
        """How many particles build() will make, known before building (None: unknown); the
        runner refuses runs that cannot fit this machine before it builds them."""
        return None

    def speed_bound(self) -> float:
        """A speed [m/s] no valid run reaches: beyond it the run is ``diverged`` even if the
        data stay finite. Default 10 c0 (a weakly compressible solution needs speeds well
        below c0)."""
        return 10.0 * self.c0

    def wall_motion(self, body: str, t: float) -> tuple[float, float, float, float, float, float]:
        """Rigid motion of wall body ``body`` at time t [s]: displacement from its t = 0
        position (dx, dy) [m], velocity (u, v) [m/s] and acceleration (ax, ay) [m/s^2].
        Default: every wall is fixed."""
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0

    def periodic_box(self) -> tuple[float, float, float, float] | None:
        """(x0, y0, Lx, Ly): the axes with L > 0 are periodic on [x0, x0 + L) (every pair
        then uses the minimum image and positions are wrapped); None: no periodic axis."""
        return None

    def exact_outline(self, t: float) -> np.ndarray | None:
        """The exact shape at time t as a closed polyline (2, M) [m], drawn over the particle
        snapshots; None when there is none."""
        return None

    def snapshot_window(self, t: float) -> tuple[float, float, float, float] | None:
        """(x0, x1, y0, y1) [m]: the part of the domain the particle snapshots at time t show
        (e.g. the region near a plate when the flow has spread far); None: every particle."""
        return None

    def snapshot_fields(self, state: ParticleState, t: float) -> dict[str, np.ndarray]:
        """Arrays of the case's own kept with the particle snapshots (at the sample instants
        and t_end, after measure()), e.g. a profile along a wall for report_figures; names
        must not be the runner's (shiftbench.schema.SNAPSHOT_FIELDS). Default none."""
        return {}

    @classmethod
    def report_tables(cls, report) -> list[str]:
        """Tables of the case's own beyond the accuracy and cost tables (e.g. a paper's claims
        against the measured values): compute them from ``report`` (its ``accuracy`` table,
        ``ts``, ``sm``) and write each with ``report.save_table(frame, name, title, text)``,
        which also lists it in the report's index; return the names. Default none."""
        return []

    @classmethod
    def report_figures(cls, report) -> list[str]:
        """Figures of the case's own beyond the generic ones: draw them with ``report``
        (a :class:`shiftbench.report.CaseReport`: its tables, snapshots, labels and
        ``save``) and return the names saved. Default none."""
        return []

    @classmethod
    def suites_dir(cls):
        """Folder of the case's suite files: ``suites/`` beside the module defining it."""
        import inspect
        from pathlib import Path
        return Path(inspect.getfile(cls)).resolve().parent / "suites"

    @classmethod
    def metric(cls, name: str) -> Metric:
        """The declaration of a column (a plain one if the case does not declare it)."""
        for m in cls.metrics:
            if m.name == name:
                return m
        return Metric(name)


def _positional_count(fn) -> int:
    """How many positional parameters ``fn`` takes (self included); -1 with *args."""
    import inspect
    try:
        params = inspect.signature(fn).parameters.values()
    except (TypeError, ValueError):
        return -1
    kinds = (inspect.Parameter.POSITIONAL_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD)
    if any(p.kind is inspect.Parameter.VAR_POSITIONAL for p in params):
        return -1
    return sum(p.kind in kinds for p in params)


def _measure_with_context(measure):
    """A 0.1 ``measure(self, state, t)`` called as ``measure(state, t, ctx)``, with a
    DeprecationWarning at each call (the forces are kept on ``state.walls`` for it)."""
    import functools

    @functools.wraps(measure)
    def wrapped(self, state, t, ctx=None):
        deprecated(f"{type(self).__name__}.measure(state, t)",
                   "define measure(self, state, t, ctx) (ctx: MeasureContext)")
        if ctx is not None and state.walls is not None:
            state.walls._forces = dict(ctx.forces)
        return measure(self, state, t)
    return wrapped


class Solver(Component):
    """A time integrator. The runner calls :meth:`setup`, then :meth:`step` per step."""

    def check(self, case: Case) -> None:
        """Raise ParameterError if this solver cannot run the case (called before any run)."""

    def describe(self) -> dict:
        """Summary columns about what ran (after setup), e.g. the viscosity model."""
        return {}

    def equation_of_state(self, case: Case):
        """Object with pressure(rho), density(p), energy(rho) (vectorised) for case.build."""
        raise NotImplementedError

    def setup(self, case: Case, state: ParticleState) -> None:
        raise NotImplementedError

    def time_step(self) -> float:
        raise NotImplementedError

    def planned_time_step(self, case: Case) -> float:
        """The time step [s] a run of ``case`` will take, known before anything is built (for
        the size check); default h / c0 (CFL 1)."""
        return case.h / case.c0

    def step(self, state: ParticleState, dt: float) -> None:
        raise NotImplementedError

    def neighbors(self, state: ParticleState):
        """A neighbour list valid at the current positions."""
        raise NotImplementedError

    def body_forces(self, state: ParticleState) -> dict:
        """{body: (F_x, F_y, F_x pressure, F_y pressure)} [N/m]: the fluid's force on each
        wall body of state.walls at the current state; {} if the solver has no walls."""
        return {}

    def limit_shift(self, state: ParticleState, neighbors, displacement: np.ndarray) -> int:
        """Restrict a shifter's displacement (2, N) [m] in place where the solver's boundary
        treatment requires it (e.g. never towards a wall a particle is already close to);
        returns the number of particles changed. Default: no change."""
        return 0

    def diagnostics(self) -> dict:
        """The solver's own diagnostics since the last call, added to every sample row
        (e.g. how often its boundary treatment intervened). Default: none."""
        return {}

    def phase_timings(self) -> dict[str, float]:
        """Wall seconds per phase of the steps so far, {phase: s} (the summary's
        phase_<phase>_s columns). Default: none."""
        return {}

    def neighbor_stats(self) -> dict[str, int]:
        """{"pairs_listed": pairs in the current neighbour list, "builds": list rebuilds so
        far} (the summary's mean_neighbors_listed and neighbor_builds). Default: none."""
        return {}

    def rhs_evaluations(self) -> int:
        """Right-hand-side evaluations per step (for pair-interaction counts)."""
        return 1

    def shift_interval(self) -> int:
        """Steps between two position shifts: 1 (the default) shifts after every step, as the
        shifting papers write it; n shifts after every n-th step only. A shifter that enters
        the velocity is called at every right-hand side whatever this says, so a run of one
        with an interval above 1 is refused."""
        return 1

    #: the solver takes a shifting velocity (Shifter.enters = "velocity") through
    #: :meth:`set_shifting_velocity`; a run of such a shifter with a solver that does not is
    #: refused before anything is built
    takes_shifting_velocity: ClassVar[bool] = False

    def set_shifting_velocity(self, source) -> None:
        """Take the shifting velocity from ``source(data, t)`` -> (2, N) [m/s] or None, called
        at every right-hand-side evaluation with that stage's state ``data`` (5, N) and time
        t [s]: the particles then move with u + du and the solver adds the consistent terms
        it declares (docs/shifter-contract.md). Called once, after :meth:`setup`."""
        raise NotImplementedError(f"solver {self.name} takes no shifting velocity")

