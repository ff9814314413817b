"""Shared fixtures: small particle sets and a registry of the installed plugins."""
import os

import numba
import numpy as np
import pytest

from shiftbench.api import ParticleState
from shiftbench.neighbors import NeighborList
from shiftbench.registry import load
from shiftbench.sph.surface import detect_surface


#: inside a pytest-xdist worker (the test commands run two on two cores)
IN_A_WORKER = "PYTEST_XDIST_WORKER" in os.environ


def pytest_configure(config):
    # Two workers share two cores. OpenMP threads that wait by spinning (libgomp's default)
    # take the core the other worker needs: a dam break test beside a copy of itself, both on
    # numba's default two threads, took 150 s instead of 9 s. The passive policy reaches the
    # subprocesses the tests start too (docs/usage.md, "Threads"). A serial run (the
    # benchmarks: python -m pytest tests/benchmarks) keeps numba's defaults.
    if IN_A_WORKER:
        os.environ.setdefault("OMP_WAIT_POLICY", "passive")


#: long and independent of each other: spread over the workers one test at a time
SPREAD = ("slow", "cold_cache")


def pytest_collection_modifyitems(config, items):
    """For ``--dist loadgroup`` (README.md, "Tests"): a file's tests run on one worker, so its
    module fixtures are computed once (as ``--dist loadfile`` would), except the slow and
    cold_cache tests, which go to whichever worker is free. xdist sends its largest groups
    first and single tests last, so the short dam breaks fill the end."""
    if not config.pluginmanager.hasplugin("xdist"):  # its marker is known only with it
        return
    for item in items:
        if not any(item.get_closest_marker(m) for m in ("xdist_group", *SPREAD)):
            item.add_marker(pytest.mark.xdist_group(item.nodeid.split("::")[0]))


@pytest.fixture(autouse=True)
def one_thread_in_process():
    """In a worker, each test's own numba code on one thread (a run on more sets its count
    itself): beside the other worker a second thread only waits."""
    if IN_A_WORKER:
        numba.set_num_threads(1)


@pytest.fixture(scope="session")
def registry():
    return load()


def lattice_state(pos, rho=1000.0, dx=1.0):
    """Particles at rest at pos (2, N) with uniform density and volume dx^2."""
    n = pos.shape[1]
    data = np.zeros((5, n))
    data[0:2] = pos
    data[4] = rho
    return ParticleState(data, np.full(n, rho * dx * dx))


def square_patch(n_side, dx, jitter=0.0, seed=0):
    """n_side x n_side lattice (2, N) centred at 0, optional Gaussian jitter (in units of dx)."""
    s = (np.arange(n_side) - (n_side - 1) / 2) * dx
    x, y = np.meshgrid(s, s)
    pos = np.stack([x.ravel(), y.ravel()])
    if jitter:
        pos = pos + np.random.default_rng(seed).normal(0.0, jitter * dx, pos.shape)
    return np.ascontiguousarray(pos)


def neighbors_of(pos, h, skin=0.0):
    return NeighborList(2.0 * h, skin).rebuild(pos)


def make_context(state, h, dx, dt, u_ref=1.0, c0=15.0, skin=0.0, wall=None):
    """A ShiftContext on state with a fresh neighbour list (droplet constants by default).
    ``wall`` (bool N): particles pinned as a frame around a test patch; the shifters leave
    them where they are because they are marked free-surface particles."""
    from shiftbench.api import ShiftContext
    ctx = ShiftContext(state, neighbors_of(state.pos, h, skin), h=h, dx=dx, dt=dt, t=0.0,
                       step=0, c0=c0, rho0=1000.0, u_ref=u_ref, surface_detector=detect_surface)
    if wall is not None:
        for method in ("marrone", "lambda"):
            surface = ctx.surface(method)
            surface.free_surface = surface.free_surface | wall
    return ctx
