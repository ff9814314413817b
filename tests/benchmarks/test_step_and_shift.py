"""pytest-benchmark: one solver step and one shift call per shifter on droplets of about
8k (dx = 0.02) and 31k (dx = 0.01) particles, grouped by size. Not part of the default
test run; see README ("Benchmarks"). Numba compilation happens in the fixture, untimed."""
import numpy as np
import pytest

from shiftbench.api import ShiftContext
from shiftbench.registry import load
from shiftbench.runner import RunSpec, Simulation, build_components

REGISTRY = load()
SIZES = {"8k": 0.02, "31k": 0.01}


@pytest.fixture(scope="module", params=list(SIZES))
def droplet(request):
    """A droplet advanced a few steps (so the particles are no longer on the lattice)."""
    case, solver, shifter = build_components(
        REGISTRY, RunSpec("oscillating_droplet", "no_shifting", case_params={"dx": SIZES[request.param]}))
    sim = Simulation(case, solver, shifter)
    for _ in range(20):
        sim.advance(sim.dt)
    return request.param, sim


def test_solver_step(benchmark, droplet):
    size, sim = droplet
    benchmark.group = f"droplet {size}"
    benchmark.extra_info["particles"] = sim.state.n
    benchmark(sim.solver.step, sim.state, sim.dt)


@pytest.mark.parametrize("name", REGISTRY.names("shifters"))
def test_shift(benchmark, droplet, name):
    size, sim = droplet
    shifter = REGISTRY.get("shifters", name)()
    shifter.setup(sim.case, sim.solver)
    state, case = sim.state, sim.case

    def one_call():
        ctx = ShiftContext(state, sim.solver.neighbors(state), h=case.h, dx=case.dx, dt=sim.dt,
                           t=sim.t, step=sim.step, c0=case.c0, rho0=case.rho0, u_ref=case.U)
        return shifter.shift(state, ctx)

    one_call()  # compile
    benchmark.group = f"droplet {size}"
    benchmark.extra_info["particles"] = state.n
    res = benchmark(one_call)
    assert res.displacement is None or np.isfinite(res.displacement).all()
