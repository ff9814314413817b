"""Cell-list neighbour search producing CSR arrays (numba, parallel).

Row i of the list holds every j != i with |x_i - x_j| < radius at build time,
ordered by cell. A :class:`NeighborList` keeps a skin: built with
radius = 2h + skin, it stays valid (all pairs closer than 2h present) while no
particle has moved more than skin/2 since the build.
"""
import math

import numpy as np
from numba import njit, prange

from shiftbench.api import Diverged

#: a list with more pairs than this per particle means the particles have collapsed
MAX_MEAN_NEIGHBORS = 400


@njit(cache=True)
def _bin_particles(x, y, cell):
    n = x.shape[0]
    xmin, ymin = x.min(), y.min()
    nx = int((x.max() - xmin) / cell) + 1
    ny = int((y.max() - ymin) / cell) + 1
    cid = np.empty(n, np.int64)
    for i in range(n):
        cid[i] = int((y[i] - ymin) / cell) * nx + int((x[i] - xmin) / cell)
    # counting sort of particles by cell
    start = np.zeros(nx * ny + 1, np.int64)
    for i in range(n):
        start[cid[i] + 1] += 1
    for c in range(nx * ny):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    order = np.empty(n, np.int64)
    for i in range(n):
        order[fill[cid[i]]] = i
        fill[cid[i]] += 1
    return xmin, ymin, nx, ny, start, order


@njit(cache=True, parallel=True)
def _scan(x, y, radius, xmin, ymin, nx, ny, start, order, ptr, idx, fill):
    """Count (fill=False) or write (fill=True) the neighbours of every particle."""
    n = x.shape[0]
    r2max = radius * radius
    for i in prange(n):
        cx = int((x[i] - xmin) / radius)
        cy = int((y[i] - ymin) / radius)
        k = ptr[i] if fill else 0
        for gy in range(max(cy - 1, 0), min(cy + 2, ny)):
            for gx in range(max(cx - 1, 0), min(cx + 2, nx)):
                c = gy * nx + gx
                for s in range(start[c], start[c + 1]):
                    j = order[s]
                    if j == i:
                        continue
                    dx = x[i] - x[j]
                    dy = y[i] - y[j]
                    if dx * dx + dy * dy < r2max:
                        if fill:
                            idx[k] = j
                        k += 1
        if not fill:
            ptr[i + 1] = k


@njit(cache=True)
def build_csr(x, y, radius):
    """CSR neighbour arrays (ptr[n+1], idx[nnz]) of all pairs closer than radius."""
    n = x.shape[0]
    xmin, ymin, nx, ny, start, order = _bin_particles(x, y, radius)
    ptr = np.zeros(n + 1, np.int64)
    idx = np.empty(0, np.int64)
    _scan(x, y, radius, xmin, ymin, nx, ny, start, order, ptr, idx, False)
    for i in range(n):
        ptr[i + 1] += ptr[i]
    idx = np.empty(ptr[n], np.int64)
    _scan(x, y, radius, xmin, ymin, nx, ny, start, order, ptr, idx, True)
    return ptr, idx


@njit(cache=True, parallel=True)
def max_displacement(pos, ref):
    """max_i |pos_i - ref_i| [m] for (2, N) arrays."""
    n = pos.shape[1]
    best = np.zeros(n)
    for i in prange(n):
        dx = pos[0, i] - ref[0, i]
        dy = pos[1, i] - ref[1, i]
        best[i] = dx * dx + dy * dy
    return math.sqrt(best.max()) if n > 0 else 0.0


@njit(cache=True, parallel=True)
def count_within(x, y, ptr, idx, radius):
    """Number of listed pairs (i, j) closer than radius (each ordered pair once)."""
    n = x.shape[0]
    counts = np.zeros(n, np.int64)
    r2 = radius * radius
    for i in prange(n):
        c = 0
        for k in range(ptr[i], ptr[i + 1]):
            j = idx[k]
            if (x[i] - x[j]) ** 2 + (y[i] - y[j]) ** 2 < r2:
                c += 1
        counts[i] = c
    return counts.sum()


class NeighborList:
    """CSR neighbour list with a Verlet skin.

    ``ptr``/``idx``: row i's neighbours are ``idx[ptr[i]:ptr[i+1]]`` (self excluded).
    """

    def __init__(self, support: float, skin: float) -> None:
        if support <= 0 or skin < 0:
            raise ValueError("support must be > 0 and skin >= 0")
        self.support, self.skin = support, skin
        self.ptr = self.idx = self._ref = None
        self.builds = 0

    def update(self, pos: np.ndarray) -> "NeighborList":
        """Rebuild if some particle moved more than skin/2 since the last build."""
        if self._ref is None or self._ref.shape != pos.shape or \
                max_displacement(pos, self._ref) > 0.5 * self.skin:
            self.rebuild(pos)
        return self

    def rebuild(self, pos: np.ndarray) -> "NeighborList":
        if not np.isfinite(pos).all():
            raise Diverged("non-finite particle positions")
        lo, hi = pos.min(axis=1), pos.max(axis=1)
        cells = np.prod((hi - lo) / (self.support + self.skin) + 1.0)
        if cells > 64 * pos.shape[1] + 1e6:  # particles flung far apart: the grid would explode
            raise Diverged(f"particles spread over {cells:.3g} cells")
        self.ptr, self.idx = build_csr(pos[0], pos[1], self.support + self.skin)
        if self.ptr[-1] > MAX_MEAN_NEIGHBORS * pos.shape[1]:
            raise Diverged(f"particles clustered: {self.ptr[-1] / pos.shape[1]:.0f} neighbours "
                           "per particle on average")
        self._ref = pos.copy()
        self.builds += 1
        return self

    @property
    def n_pairs(self) -> int:
        return int(self.ptr[-1])
