"""The kernel this process compiles and the neighbour search (docs/equations.md §1).

The kernel's tests hold for whichever kernel SHIFTBENCH_KERNEL chose; the last test runs them
again in a process that compiles the other one (test_every_kernel_passes_the_kernel_tests).
"""
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from scipy.integrate import quad

from shiftbench import kernel_choice, kernels
from shiftbench.neighbors import build_csr

#: -W''(0) h^4 of each kernel, from its formula in docs/equations.md §1: 35 / (4 pi) for
#: Wendland C2 (5 alpha_D / h^2 at q = 0), 840 / (478 pi) for the quintic spline
#: (20 alpha_D / h^2 (27 - 6 * 8 + 15))
BETA_H4 = {"wendland_c2": 35 / (4 * math.pi), "quintic_spline": 840 / (478 * math.pi)}
#: the support radius in units of h each paper gives
SUPPORTS = {"wendland_c2": 2.0, "quintic_spline": 3.0}


def test_the_chosen_kernel_is_the_one_compiled():
    assert kernels.NAME == kernel_choice.name() and kernels.SUPPORT == SUPPORTS[kernels.NAME]
    assert set(kernels.KERNELS) == set(kernel_choice.KERNELS) == set(BETA_H4)


@pytest.mark.parametrize("h", [0.015, 0.075, 1.0])
def test_normalised(h):
    integral, _ = quad(lambda r: 2 * math.pi * r * kernels.w(r, h), 0, kernels.SUPPORT * h,
                       points=[h, 2 * h], epsabs=1e-13)
    assert integral == pytest.approx(1.0, abs=1e-10)


def test_compact_support():
    edge = kernels.SUPPORT
    assert kernels.w(edge, 1.0) == 0.0 and kernels.dw(edge + 0.5, 1.0) == 0.0
    assert kernels.w(edge - 0.001, 1.0) > 0 and kernels.dw_over_r(edge + 0.5, 1.0) == 0.0
    assert kernels.w_clipped(edge + 0.5, 1.0) == 0.0


@pytest.mark.parametrize("q", [0.05, 0.3, 0.5, 0.9, 1.3, 1.9, 2.4, 2.9])
def test_derivatives_against_finite_differences(q):
    if q >= kernels.SUPPORT:
        pytest.skip("beyond this kernel's support")
    h, eps = 0.7, 1e-6
    r = q * h
    fd1 = (kernels.w(r + eps, h) - kernels.w(r - eps, h)) / (2 * eps)
    fd2 = (kernels.dw(r + eps, h) - kernels.dw(r - eps, h)) / (2 * eps)
    assert kernels.dw(r, h) == pytest.approx(fd1, rel=1e-7, abs=1e-9)
    assert kernels.d2w(r, h) == pytest.approx(fd2, rel=1e-7, abs=1e-9)
    assert kernels.dw_over_r(r, h) == pytest.approx(kernels.dw(r, h) / r, rel=1e-12)
    assert kernels.w_clipped(r, h) == pytest.approx(kernels.w(r, h), rel=1e-14)


@pytest.mark.parametrize("rx,ry", [(0.2, 0.1), (-0.5, 0.9), (1.1, -0.3), (0.0, 0.7)])
def test_hessian_against_finite_differences(rx, ry):
    h, eps = 0.8, 1e-6

    def grad(px, py):
        r = math.hypot(px, py)
        f = kernels.dw_over_r(r, h)
        return np.array([f * px, f * py])

    hxx, hxy, hyy = kernels.hessian(rx, ry, h)
    col_x = (grad(rx + eps, ry) - grad(rx - eps, ry)) / (2 * eps)
    col_y = (grad(rx, ry + eps) - grad(rx, ry - eps)) / (2 * eps)
    np.testing.assert_allclose([hxx, hxy], col_x, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose([hxy, hyy], col_y, rtol=1e-6, atol=1e-9)


def test_hessian_at_zero_is_minus_beta():
    h = 0.3
    beta = BETA_H4[kernels.NAME] / h ** 4
    hxx, hxy, hyy = kernels.hessian(0.0, 0.0, h)
    assert hxx == pytest.approx(-beta) and hyy == pytest.approx(-beta) and hxy == 0.0
    assert kernels.dw_over_r(0.0, h) == pytest.approx(-beta)  # W'/r -> W''(0)


def _block_matrix(kernel, h_over_dx, jitter, n=14):
    """The implicit shifting matrix [-V_j H(x_i - x_j)] (docs/equations.md §6.1) of an n x n
    lattice (dx = 1, jittered by ``jitter`` dx), from one kernel's W'' and W'/r."""
    rng = np.random.default_rng(0)
    i, j = np.meshgrid(np.arange(n), np.arange(n))
    pos = np.stack([i.ravel(), j.ravel()]).astype(float)
    pos += jitter * rng.standard_normal(pos.shape)
    h, m = h_over_dx, n * n
    rx = pos[0][:, None] - pos[0][None, :]
    ry = pos[1][:, None] - pos[1][None, :]
    r = np.hypot(rx, ry)
    a = np.vectorize(kernel.d2w)(r, h)
    b = np.vectorize(kernel.dw_over_r)(r, h)
    with np.errstate(invalid="ignore", divide="ignore"):
        ex, ey = np.where(r > 0, rx / r, 0.0), np.where(r > 0, ry / r, 0.0)
    hxx = np.where(r > 0, a * ex * ex + b * ey * ey, a)
    hyy = np.where(r > 0, a * ey * ey + b * ex * ex, a)
    hxy = np.where(r > 0, (a - b) * ex * ey, 0.0)
    big = np.empty((2 * m, 2 * m))
    big[0::2, 0::2], big[0::2, 1::2], big[1::2, 0::2], big[1::2, 1::2] = -hxx, -hxy, -hxy, -hyy
    return np.linalg.eigvalsh(big)


@pytest.mark.parametrize("jitter", [0.0, 0.1])
def test_how_each_kernel_conditions_the_implicit_system(jitter):
    """Wendland C2 (positive definite by construction) gives a well-conditioned system at our
    h = 1.5 dx; the quintic spline at the same support (h = dx) a positive definite but
    ill-conditioned one, and at h = 1.3 dx an indefinite one (a B-spline's Fourier transform
    changes sign): why L-NIIPS's conjugate gradient runs to its iteration limit under the
    quintic spline (docs/equations.md §1.1)."""
    wendland = _block_matrix(kernels.KERNELS["wendland_c2"], 1.5, jitter)
    assert wendland.min() > 0.1 * wendland.max()  # condition number below 10
    quintic = _block_matrix(kernels.KERNELS["quintic_spline"], 1.0, jitter)
    assert 0.0 < quintic.min() < 1e-3 * quintic.max()  # condition number above 1,000
    wider = _block_matrix(kernels.KERNELS["quintic_spline"], 1.3, jitter)
    assert wider.min() < 0.0 < wider.max()


@pytest.mark.cold_cache
def test_every_kernel_passes_the_kernel_tests(tmp_path):
    """The tests above in a process that compiles the other kernel, with its own cache folder
    (numba's key does not know the kernel inlined into an entry)."""
    other = [k for k in kernel_choice.KERNELS if k != kernels.NAME][0]
    env = {**os.environ, kernel_choice.ENV: other, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    out = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                          "-p", "no:xdist", __file__, "-k", "not neighbour and not every_kernel"],
                         env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout[-3000:]
    assert " passed" in out.stdout and " failed" not in out.stdout
    assert list((tmp_path / "cache" / f"kernel-{other}").rglob("kernels.*.nbc"))
    assert not list((tmp_path / "cache").glob("shiftbench_*"))  # nothing in the default's place


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_neighbour_search_equals_brute_force(seed):
    rng = np.random.default_rng(seed)
    n, radius = 700, 0.07
    x, y = rng.random(n), rng.random(n) * 0.6
    ptr, idx = build_csr(x, y, radius, np.zeros(4))
    d2 = (x[:, None] - x[None]) ** 2 + (y[:, None] - y[None]) ** 2
    np.fill_diagonal(d2, np.inf)
    for i in range(n):
        expected = np.flatnonzero(d2[i] < radius ** 2)
        np.testing.assert_array_equal(np.sort(idx[ptr[i]:ptr[i + 1]]), expected)


def test_neighbour_list_refuses_broken_states():
    from shiftbench.api import Diverged
    from shiftbench.neighbors import NeighborList
    pos = np.random.default_rng(0).random((2, 50))
    nl = NeighborList(0.1, 0.01)
    nl.rebuild(pos)
    bad = pos.copy()
    bad[0, 3] = np.nan
    with pytest.raises(Diverged, match="non-finite"):
        nl.rebuild(bad)
    with pytest.raises(Diverged, match="clustered"):
        nl.rebuild(np.zeros((2, 1000)) + 1e-9 * np.random.default_rng(1).random((2, 1000)))
    far = pos.copy()
    far[0, 0] = 1e9
    with pytest.raises(Diverged, match="spread"):
        nl.rebuild(far)
