"""WCSPH solver physics on the oscillating droplet (issue 2 acceptance)."""
import numpy as np
import pytest

from shiftbench.geometry import ellipse_axes
from shiftbench.simulation import Simulation
from shiftbench.spec import RunSpec, build_components

T_QUARTER = 1.206836      # first maximum of the semi-major axis [s]
T_THREE_QUARTERS = 3 * T_QUARTER  # the next extreme of the axes [s]


def simulation(registry, **case_params):
    case, solver, shifter = build_components(
        registry, RunSpec("oscillating_droplet", "no_shifting", case_params=case_params))
    return Simulation(case, solver, shifter)


def test_mass_and_momentum_conserved(registry):
    """Masses never change and the pair forces are antisymmetric: with Omega = 0 the total
    momentum stays at its initial value to round-off."""
    sim = simulation(registry, dx=0.1, Omega=0.0)
    m0 = sim.state.mass.copy()
    p0 = sim.state.vel @ sim.state.mass
    for _ in range(20):
        sim.advance(sim.dt)
    assert np.array_equal(sim.state.mass, m0)
    assert sim.state.mass.sum() == m0.sum()
    p = sim.state.vel @ sim.state.mass
    scale = np.abs(sim.state.vel).max() * m0.sum()
    assert np.all(np.abs(p - p0) < 1e-12 * scale)


@pytest.mark.parametrize("dx,limit", [(0.05, 0.02), (0.025, 0.02)])
def test_droplet_at_rest_stays_at_rest(registry, dx, limit):
    """A0 = 0: the hydrostatic initial state must not start moving (max speed after 1 s
    measured 0.014 m/s at dx = 0.05 and 0.011 m/s at 0.025, against U = 1 m/s; the outer
    lattice layer relaxes by up to 0.46 dx / 0.33 dx meanwhile, printed, not asserted)."""
    sim = simulation(registry, dx=dx, A0=0.0)
    pos0 = sim.state.pos.copy()
    sim.advance_to(1.0)
    speed = np.hypot(*sim.state.vel)
    drift = np.hypot(*(sim.state.pos - pos0)).max()
    print(f"dx={dx}: max speed after 1 s = {speed.max():.4f} m/s, max drift {drift / dx:.3f} dx")
    assert speed.max() < limit


@pytest.fixture(scope="module")
def droplet_runs(registry):
    """Semi-axis errors at the first maximum and at 3/4 of the period for dx = 0.05 and 0.025
    (measured: a off by -0.6 % / -0.7 % at T/4, +3.0 % / +1.8 % at 3T/4). The paper's
    instant, 15.687 s, is the Table II suite's (its reports compare the resolutions): run
    here it was 80 % of this file's time."""
    out = {}
    for dx in (0.05, 0.025):
        sim = simulation(registry, dx=dx, t_end=T_THREE_QUARTERS)
        errors = []
        for t in (T_QUARTER, T_THREE_QUARTERS):
            sim.advance_to(t)
            a, b, _, _ = ellipse_axes(sim.state.mass, sim.state.data[0], sim.state.data[1], dx)
            _, a_ex, b_ex = sim.case.exact(t)
            errors.append((a / a_ex - 1.0, b / b_ex - 1.0))
        out[dx] = errors
        print(f"dx={dx}: a error at T/4 {errors[0][0]:+.4f}, at 3T/4 {errors[1][0]:+.4f}")
    return out


@pytest.mark.slow
@pytest.mark.xdist_group("droplet_convergence")  # one worker computes droplet_runs
@pytest.mark.parametrize("dx", [0.05, 0.025])
def test_semi_major_axis_at_first_maximum(droplet_runs, dx):
    assert abs(droplet_runs[dx][0][0]) < 0.015


@pytest.mark.slow
@pytest.mark.xdist_group("droplet_convergence")
def test_axis_error_converges(droplet_runs):
    assert abs(droplet_runs[0.025][1][0]) < abs(droplet_runs[0.05][1][0])


ALLOCATION_PROBE = """
import json, tracemalloc
from numba.core.runtime import rtsys
from shiftbench.registry import load
from shiftbench.simulation import Simulation
from shiftbench.spec import RunSpec, build_components
out = {}
for dx in (0.05, 0.025):
    # a skin of 3 dx: no neighbour-list rebuild (which allocates the new list) in 5 steps
    case, solver, shifter = build_components(load(), RunSpec(
        "oscillating_droplet", "no_shifting", case_params={"dx": dx}, solver_params={"skin": 3.0}))
    sim = Simulation(case, solver, shifter)
    for _ in range(3):
        solver.step(sim.state, sim.dt)
    builds = solver.nlist.builds
    tracemalloc.start()
    s0 = rtsys.get_allocation_stats()
    for _ in range(5):
        solver.step(sim.state, sim.dt)
    s1 = rtsys.get_allocation_stats()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    out[dx] = {"n": sim.state.n, "state_bytes": sim.state.data.nbytes, "peak": peak,
               "nrt": (s1.alloc - s0.alloc) / 5, "rebuilds": solver.nlist.builds - builds}
print(json.dumps(out))
"""


def test_step_allocates_nothing_proportional_to_n():
    """Between neighbour-list rebuilds a RK4 step allocates no arrays (as TrixiParticles.jl
    checks zero allocations): Python/numpy memory traced by tracemalloc stays below 4 KB
    (the state is 50-200 KB here), and numba's own allocations (counted, not sized, by
    NRT stats: its per-launch scheduling blocks, 84 per step when written) keep the same
    count per step at 1.3k and 5k particles."""
    import json
    import os
    import subprocess
    import sys
    env = {**os.environ, "NUMBA_NRT_STATS": "1"}
    res = subprocess.run([sys.executable, "-c", ALLOCATION_PROBE], env=env, check=True,
                         capture_output=True, text=True)
    coarse, fine = json.loads(res.stdout.strip().splitlines()[-1]).values()
    for r in (coarse, fine):
        assert r["rebuilds"] == 0
        assert r["peak"] < 4096 < r["state_bytes"] / 10, r
    assert coarse["nrt"] == fine["nrt"] <= 128, (coarse, fine)


@pytest.mark.parametrize("kind", ["linear", "tait"])
def test_clipped_equation_of_state_keeps_its_energy_consistent(kind):
    """negative_pressure = clip: p >= 0, p unchanged above rho0, and the internal energy still
    satisfies de/drho = p / rho^2 (so the energy budgets stay budgets)."""
    from shiftbench.sph.wcsph import EquationOfState
    full, clipped = (EquationOfState(kind, 20.0, 1000.0, clip) for clip in (False, True))
    rho = np.linspace(950.0, 1050.0, 2001)
    rho = rho[np.abs(rho - 1000.0) > 1.0]  # the kink at rho0
    assert np.all(clipped.pressure(rho) >= 0.0)
    assert np.array_equal(clipped.pressure(rho[rho > 1000.0]), full.pressure(rho[rho > 1000.0]))
    eps = 1e-4
    dedrho = (clipped.energy(rho + eps) - clipped.energy(rho - eps)) / (2 * eps)
    assert np.allclose(dedrho, clipped.pressure(rho) / rho ** 2, rtol=1e-5, atol=1e-9)
    assert np.all(clipped.energy(rho[rho < 1000.0]) == 0.0)


@pytest.mark.parametrize("negative_pressure", ["keep", "clip"])
def test_clipped_pressure_carries_no_tension(registry, negative_pressure):
    """A drop at rest expanded to 0.99 rho0: with its tension kept the surface is pulled in
    (-c0^2 0.01 rho0 acting over the truncated support); clipped, nothing moves it."""
    case, solver, shifter = build_components(registry, RunSpec(
        "elliptical_drop", "no_shifting", case_params={"dx": 0.1},
        solver_params={"negative_pressure": negative_pressure}))
    sim = Simulation(case, solver, shifter)
    data = sim.state.data.copy()
    data[2:4] = 0.0
    data[4] = 0.99 * case.rho0
    out = np.empty_like(data)
    sim.solver.rates(data, sim.state.mass, out)
    accel = np.hypot(out[2], out[3]).max()
    assert sim.solver.describe()["negative_pressure"] == negative_pressure
    if negative_pressure == "keep":
        assert accel > 0.1 * case.c0 ** 2 * 0.01 / case.dx  # the tension's scale
    else:
        assert accel < 1e-12


def test_density_gradient_once_per_step_is_close_to_every_stage(registry):
    """density_gradient = first_stage reuses the step's first <grad rho> in stages 2-4.
    Measured at dx = 0.05 after 100 steps: positions within 3.1e-4 dx of the every-stage
    run, density within 6e-5 (and at dx = 0.01 over 0.4 s the axis errors agree to 7e-8);
    setting the gradient to zero in stages 2-4 instead moves them by 1.4e-2 dx and 1.6e-4.
    The bounds sit between the two; and the positions differ (the option acts)."""
    runs = {}
    for choice in ("every_stage", "first_stage"):
        case, solver, shifter = build_components(registry, RunSpec(
            "oscillating_droplet", "no_shifting", case_params={"dx": 0.05},
            solver_params={"density_gradient": choice}))
        sim = Simulation(case, solver, shifter)
        for _ in range(100):
            sim.advance(sim.dt)
        runs[choice] = sim
    a, b = runs["every_stage"].state, runs["first_stage"].state
    dx = runs["every_stage"].case.dx
    difference = np.abs(a.pos - b.pos).max() / dx
    assert 0.0 < difference < 2e-3
    assert np.abs(a.data[4] - b.data[4]).max() < 1e-4 * a.data[4].max()


def test_the_integrators_have_their_order(registry):
    """The droplet (dx = 0.05) over one CFL-1 step dt made as 2 and as 4 steps, against 32
    RK4 steps: halving the step divides the velocity error of the midpoint predictor-corrector
    by about 2^2 and RK4's by about 2^4 (measured 3.4 and 13.1, not yet asymptotic; an Euler
    step in place of the midpoint would give 2, RK4 at second order 4)."""
    def run(integrator, dt, steps):
        case, solver, shifter = build_components(registry, RunSpec(
            "oscillating_droplet", "no_shifting", case_params={"dx": 0.05},
            solver_params={"integrator": integrator}))
        sim = Simulation(case, solver, shifter)
        for _ in range(steps):
            sim.advance(dt)
        return sim.state.data.copy(), sim.dt
    _, dt = run("rk4", 1e-9, 0)
    reference, _ = run("rk4", dt / 32.0, 32)
    for integrator, low, high in (("midpoint", 2.8, 5.6), ("rk4", 11.0, 22.0)):
        errors = [np.abs(run(integrator, dt / m, m)[0] - reference)[2:4].max() for m in (2, 4)]
        assert low < errors[0] / errors[1] < high, (integrator, errors)


def test_shifting_every_nth_step(registry):
    """wcsph.shift_every = 3: the position shift comes after steps 3 and 6 only, and with the
    displacement the law gives for one step (not three times it); a velocity-type shifter
    with n = 3 is refused."""
    from shiftbench.api import ParameterError
    moved = {}
    for n in (1, 3):
        sim = Simulation(*build_components(registry, RunSpec(
            "oscillating_droplet", "delta_plus", case_params={"dx": 0.1},
            solver_params={"shift_every": n})))
        moved[n] = []
        for _ in range(6):
            sim.advance(sim.dt)
            moved[n].append(sim.max_shift)
    assert all(m > 0 for m in moved[1])
    assert [m > 0 for m in moved[3]] == [False, False, True, False, False, True]
    # one step's law on a lattice two unshifted steps more disordered (1.6 times the shift of
    # n = 1 at step 3, measured); scaled by n it would be about 5 times
    assert 1.0 < moved[3][2] / moved[1][2] < 2.0
    with pytest.raises(ParameterError, match="every 3 steps does not apply"):
        build_components(registry, RunSpec("oscillating_droplet", "delta_plus_consistent",
                                           case_params={"dx": 0.1},
                                           solver_params={"shift_every": 3}))


def test_a_divergence_inside_a_step_names_the_step_and_the_particle(registry):
    """Particle 5's velocity NaN (and particle 6 flung, so that a stage rebuilds the neighbour
    list): the run stops in step 1's neighbour search, naming the particle and the step, and
    what was non-finite at the step's start."""
    from shiftbench.api import Diverged
    sim = Simulation(*build_components(registry, RunSpec("oscillating_droplet", "no_shifting",
                                                         case_params={"dx": 0.1})))
    sim.state.data[2, 5] = np.nan
    sim.state.data[2, 6] = 50.0 * sim.case.dx / sim.dt
    with pytest.raises(Diverged) as caught:
        sim.advance(sim.dt)
    text = str(caught.value)
    assert text.startswith("non-finite positions of 1 of 316 particle(s) in a neighbour search, "
                           "the first particle 5, within the solver step of step 1"), text
    assert "the first, particle 5" in text  # the start state's NaN, by quantity
