"""pytest-benchmark: the implicit shifters' linear solve on systems captured from a running
droplet (lniips, after 150 steps), numba's CG against scipy.sparse.linalg.cg on the same
block matrix, plain and with Jacobi, algebraic multigrid and incomplete-LU preconditioners, each timed
with its setup (issue "Performance, round two", point 2: the numba CG's place measured,
not assumed). Iterations and the agreement of the
solutions go into extra_info. Not part of the default test run."""
import time

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from shiftbench import implicit
from shiftbench.registry import load
from shiftbench.simulation import Simulation
from shiftbench.spec import RunSpec, build_components

REGISTRY = load()
SIZES = {"8k": 0.02, "31k": 0.01}


@pytest.fixture(scope="module", params=list(SIZES))
def system(request):
    """The last system lniips solved after 150 steps: (indptr, indices, data, rhs, rtol)."""
    case, solver, shifter = build_components(REGISTRY, RunSpec(
        "oscillating_droplet", "lniips", case_params={"dx": SIZES[request.param]}))
    sim = Simulation(case, solver, shifter)
    captured = []
    original = implicit.cg

    def spy(indptr, indices, data, rhs, rtol, maxiter):
        captured[:] = [(indptr.copy(), indices.copy(), data.copy(), rhs.copy(), rtol)]
        return original(indptr, indices, data, rhs, rtol, maxiter)

    implicit.cg = spy
    try:
        for _ in range(150):
            sim.advance(sim.dt)
    finally:
        implicit.cg = original
    assert captured, "lniips solved no system in 150 steps"
    return request.param, captured[0]


def _scipy_matrix(indptr, indices, data):
    """The symmetric 2x2 blocks (xx, xy, yy) as a scipy BSR matrix."""
    blocks = np.empty((data.shape[0], 2, 2))
    blocks[:, 0, 0], blocks[:, 0, 1], blocks[:, 1, 0], blocks[:, 1, 1] = (
        data[:, 0], data[:, 1], data[:, 1], data[:, 2])
    m = indptr.shape[0] - 1
    return sp.bsr_matrix((blocks, indices, indptr), shape=(2 * m, 2 * m))


def test_numba_cg(benchmark, system):
    size, (indptr, indices, data, rhs, rtol) = system
    implicit.cg(indptr, indices, data, rhs, rtol, 1000)  # compiled outside the timing
    benchmark.group = f"implicit solve {size}"
    x, it, res = benchmark(implicit.cg, indptr, indices, data, rhs, rtol, 1000)
    benchmark.extra_info.update(unknowns=2 * rhs.shape[0], iterations=it, residual=res)
    assert res <= rtol


@pytest.mark.parametrize("preconditioner", ["none", "jacobi"])
def test_scipy_cg(benchmark, system, preconditioner):
    size, (indptr, indices, data, rhs, rtol) = system
    a = _scipy_matrix(indptr, indices, data).tocsr()
    b = rhs.reshape(-1)
    m = None
    if preconditioner == "jacobi":
        m = sp.diags(1.0 / a.diagonal())
    count = [0]

    def solve():
        count[0] = 0
        return spla.cg(a, b, rtol=rtol, atol=0.0, maxiter=1000, M=m,
                       callback=lambda _: count.__setitem__(0, count[0] + 1))

    benchmark.group = f"implicit solve {size}"
    x, info = benchmark(solve)
    ref, _, _ = implicit.cg(indptr, indices, data, rhs, rtol, 1000)
    benchmark.extra_info.update(unknowns=b.size, iterations=count[0],
                                max_difference_to_numba_cg=float(np.abs(x - ref.reshape(-1)).max()
                                                                 / np.abs(ref).max()))
    assert info == 0
    assert np.linalg.norm(a @ x - b) <= 1.01 * rtol * np.linalg.norm(b)


def _amg(pyamg, a, kind):
    """pyamg hierarchies: smoothed aggregation with the 2x2 blocks as the near-null-space
    unit (default, and unsmoothed aggregation: a cheaper setup), or classical Ruge-Stueben."""
    if kind == "ruge_stuben":
        return pyamg.ruge_stuben_solver(a.tocsr())
    b = np.kron(np.ones((a.shape[0] // 2, 1)), np.eye(2))
    return pyamg.smoothed_aggregation_solver(a, B=b, smooth=None if kind == "unsmoothed" else "jacobi")


@pytest.mark.parametrize("kind", ["smoothed", "unsmoothed", "ruge_stuben"])
def test_pyamg_preconditioned_cg(benchmark, system, kind):
    """Algebraic multigrid (pyamg) as CG's preconditioner, timed with its setup, since a new
    system comes every step; the setup alone in extra_info."""
    pyamg = pytest.importorskip("pyamg")
    size, (indptr, indices, data, rhs, rtol) = system
    a = _scipy_matrix(indptr, indices, data)
    b = rhs.reshape(-1)
    count = [0]

    def solve(m):
        count[0] = 0
        ml = _amg(pyamg, m, kind)
        return spla.cg(m, b, rtol=rtol, atol=0.0, maxiter=1000, M=ml.aspreconditioner(),
                       callback=lambda _: count.__setitem__(0, count[0] + 1))

    benchmark.group = f"implicit solve {size}"
    # a fresh copy per round (untimed): pyamg's setup changes the matrix it is given
    x, info = benchmark.pedantic(solve, setup=lambda: ((a.copy(),), {}), rounds=5)
    t0 = time.perf_counter()
    levels = len(_amg(pyamg, a.copy(), kind).levels)
    benchmark.extra_info.update(unknowns=b.size, iterations=count[0], levels=levels,
                                setup_s=time.perf_counter() - t0)
    assert info == 0
    assert np.linalg.norm(a @ x - b) <= 1.01 * rtol * np.linalg.norm(b)


def test_ilu_preconditioned_cg(benchmark, system):
    """An incomplete LU factorisation (SuperLU's spilu, fill factor 2, drop tolerance 1e-3;
    fill 1 did not converge in 1,000 iterations) as CG's preconditioner, with its setup."""
    size, (indptr, indices, data, rhs, rtol) = system
    a = _scipy_matrix(indptr, indices, data).tocsc()
    b = rhs.reshape(-1)
    count = [0]

    def solve(m):
        count[0] = 0
        ilu = spla.spilu(m, fill_factor=2, drop_tol=1e-3)
        return spla.cg(m, b, rtol=rtol, atol=0.0, maxiter=1000,
                       M=spla.LinearOperator(m.shape, ilu.solve),
                       callback=lambda _: count.__setitem__(0, count[0] + 1))

    benchmark.group = f"implicit solve {size}"
    x, info = benchmark.pedantic(solve, setup=lambda: ((a.copy(),), {}), rounds=5)
    t0 = time.perf_counter()
    spla.spilu(a.copy(), fill_factor=2, drop_tol=1e-3)
    benchmark.extra_info.update(unknowns=b.size, iterations=count[0],
                                setup_s=time.perf_counter() - t0)
    assert info == 0
    assert np.linalg.norm(a @ x - b) <= 1.01 * rtol * np.linalg.norm(b)


def test_matvec(benchmark, system):
    """One block mat-vec, the unit of CG's cost (per iteration: one mat-vec and two vector
    updates)."""
    size, (indptr, indices, data, rhs, rtol) = system
    out = np.empty_like(rhs)
    implicit.bsr_matvec(indptr, indices, data, rhs, out)
    benchmark.group = f"implicit solve {size}"
    benchmark.extra_info.update(unknowns=2 * rhs.shape[0], blocks=int(indices.shape[0]))
    benchmark(implicit.bsr_matvec, indptr, indices, data, rhs, out)
