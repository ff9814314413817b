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
    """Counting sort of the particles by cell (row-major, cell side ``cell``): the cell
    grid, start[c] (first sorted slot of cell c), order (particle at each slot) and the
    coordinates in that order, so that a row of neighbouring cells is one contiguous
    slice of xs, ys."""
    n = x.shape[0]
    xmin, ymin = x.min(), y.min()
    nx = int((x.max() - xmin) / cell) + 1
    ny = int((y.max() - ymin) / cell) + 1
    cid = np.empty(n, np.int64)
    for i in range(n):
        cid[i] = int((y[i] - ymin) / cell) * nx + int((x[i] - xmin) / cell)
    start = np.zeros(nx * ny + 1, np.int64)
    for i in range(n):
        start[cid[i] + 1] += 1
    for c in range(nx * ny):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    order = np.empty(n, np.int64)
    xs = np.empty(n)
    ys = np.empty(n)
    for i in range(n):
        s = fill[cid[i]]
        order[s] = i
        xs[s] = x[i]
        ys[s] = y[i]
        fill[cid[i]] += 1
    return xmin, ymin, nx, ny, start, order, xs, ys


#: cells of side radius / CELL_SPLIT, searched CELL_SPLIT cells each way: fewer candidates
#: (25/4 radius^2 instead of 9 radius^2 at 2) for a longer, still contiguous, row of cells
CELL_SPLIT = 2


@njit(cache=True, inline="always")
def _stencil_row(start, nx, cx, gy, split):
    """Sorted-slot range [lo, hi) of the cells cx - split .. cx + split of cell row gy."""
    return start[gy * nx + max(cx - split, 0)], start[gy * nx + min(cx + split, nx - 1) + 1]


@njit(cache=True, parallel=True)
def _count(xs, ys, radius, xmin, ymin, nx, ny, start, order, ptr, split):
    """ptr[i + 1] = number of neighbours of particle i. The loop runs over sorted slots,
    so that consecutive iterations share their candidate cells; a row of cells is one
    contiguous slice of xs, ys."""
    n = xs.shape[0]
    r2max = radius * radius
    cell = radius / split
    for si in prange(n):
        xi = xs[si]
        yi = ys[si]
        cx = int((xi - xmin) / cell)
        cy = int((yi - ymin) / cell)
        k = 0
        for gy in range(max(cy - split, 0), min(cy + split + 1, ny)):
            lo, hi = _stencil_row(start, nx, cx, gy, split)
            for s in range(lo, hi):
                dx = xi - xs[s]
                dy = yi - ys[s]
                k += dx * dx + dy * dy < r2max
        ptr[order[si] + 1] = k - 1  # minus the particle itself


@njit(cache=True, parallel=True)
def _fill(xs, ys, radius, xmin, ymin, nx, ny, start, order, ptr, idx, split, chunks, scratch_len):
    """Write the neighbours of every particle into idx[ptr[i]:ptr[i + 1]]. Branch-free
    compaction into a per-chunk scratch row (store always, advance on a hit), then a copy."""
    n = xs.shape[0]
    r2max = radius * radius
    cell = radius / split
    for c in prange(chunks):
        buf = np.empty(scratch_len, np.int64)
        for si in range(c * n // chunks, (c + 1) * n // chunks):
            xi = xs[si]
            yi = ys[si]
            cx = int((xi - xmin) / cell)
            cy = int((yi - ymin) / cell)
            m = 0
            for gy in range(max(cy - split, 0), min(cy + split + 1, ny)):
                lo, hi = _stencil_row(start, nx, cx, gy, split)
                for s in range(lo, hi):
                    dx = xi - xs[s]
                    dy = yi - ys[s]
                    buf[m] = s
                    m += (dx * dx + dy * dy < r2max) & (s != si)
            i = order[si]
            base = ptr[i]
            for q in range(m):
                idx[base + q] = order[buf[q]]


@njit(cache=True)
def build_csr(x, y, radius, split=CELL_SPLIT):
    """CSR neighbour arrays (ptr[n+1], idx[nnz]) of all pairs closer than radius."""
    n = x.shape[0]
    xmin, ymin, nx, ny, start, order, xs, ys = _bin_particles(x, y, radius / split)
    ptr = np.zeros(n + 1, np.int64)
    _count(xs, ys, radius, xmin, ymin, nx, ny, start, order, ptr, split)
    for i in range(n):
        ptr[i + 1] += ptr[i]
    idx = np.empty(ptr[n], np.int64)
    # scratch: the most candidates a particle can have
    most = 0
    for gy in range(ny):
        for gx in range(nx):
            a = 0
            for ry in range(max(gy - split, 0), min(gy + split + 1, ny)):
                lo, hi = _stencil_row(start, nx, gx, ry, split)
                a += hi - lo
            most = max(most, a)
    _fill(xs, ys, radius, xmin, ymin, nx, ny, start, order, ptr, idx, split, 64, most + 1)
    return ptr, idx


@njit(cache=True, parallel=True)
def max_displacement(pos, ref):
    """max_i |pos_i - ref_i| [m] for (2, N) arrays (a parallel max reduction, no temporaries)."""
    best = 0.0
    for i in prange(pos.shape[1]):
        dx = pos[0, i] - ref[0, i]
        dy = pos[1, i] - ref[1, i]
        best = max(best, dx * dx + dy * dy)
    return math.sqrt(best)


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
