"""Cell-list neighbour search producing CSR arrays (numba, parallel).

Row i of the list holds every j != i with |x_i - x_j| < radius at build time,
ordered by cell; on a periodic axis |x_i - x_j| is the minimum-image distance. A :class:`NeighborList` keeps a skin: built with
radius = 2h + skin, it stays valid (all pairs closer than 2h present) while no
particle has moved more than skin/2 since the build.
"""
import math

import numpy as np
from numba import njit, prange, types
from numba.extending import overload

from shiftbench import kernels
from shiftbench.api import Diverged

#: a list with more pairs than this per particle means the particles have collapsed
MAX_MEAN_NEIGHBORS = 400


@njit(cache=True)
def _axis_grid(v, cell, lo, length):
    """(origin, cell count, cell side) of one axis: the particles' extent for an open axis
    (length = 0), the box [lo, lo + length) cut into whole cells for a periodic one."""
    if length > 0.0:
        n = max(int(length / cell), 1)
        return lo, n, length / n
    vmin = v.min()
    return vmin, int((v.max() - vmin) / cell) + 1, cell


@njit(cache=True, inline="always")
def _wrapped(v, origin, length):
    """v moved into [origin, origin + length) on a periodic axis (length > 0), else v.
    floor, not %: numba's float % made the binning loop 15x slower."""
    if length > 0.0:
        return v - length * math.floor((v - origin) / length)
    return v


@njit(cache=True, inline="always")
def _cell_of(v, origin, cell, n):
    """Cell index of a (wrapped) coordinate v on an axis."""
    return min(max(int((v - origin) / cell), 0), n - 1)


@njit(cache=True)
def _bin_particles(x, y, cell, box):
    """Counting sort of the particles by cell (row-major, cells of side >= ``cell``): the
    grid, start[c] (first sorted slot of cell c), order (particle at each slot) and the
    coordinates in that order, wrapped into the periodic axes, so that a row of
    neighbouring cells is one contiguous slice of xs, ys (two slices where a periodic row
    wraps). Positions need not be wrapped on input."""
    n = x.shape[0]
    xmin, nx, cx = _axis_grid(x, cell, box[0], box[2])
    ymin, ny, cy = _axis_grid(y, cell, box[1], box[3])
    cid = np.empty(n, np.int64)
    xw = np.empty(n)
    yw = np.empty(n)
    for i in range(n):
        xw[i] = _wrapped(x[i], xmin, box[2])
        yw[i] = _wrapped(y[i], ymin, box[3])
        cid[i] = _cell_of(yw[i], ymin, cy, ny) * nx + _cell_of(xw[i], xmin, cx, nx)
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
        xs[s] = xw[i]
        ys[s] = yw[i]
        fill[cid[i]] += 1
    return xmin, ymin, nx, ny, cx, cy, start, order, xs, ys


#: cells of side radius / CELL_SPLIT, searched CELL_SPLIT cells each way: fewer candidates
#: (25/4 radius^2 instead of 9 radius^2 at 2) for a longer, still contiguous, row of cells
CELL_SPLIT = 2


@njit(cache=True, inline="always")
def _stencil_row(start, nx, cx, gy, split, wrap):
    """Sorted-slot ranges [a0, b0) and [a1, b1) of the cells cx - split .. cx + split of cell
    row gy: one range, or two where a periodic row (``wrap``) crosses the seam."""
    lo, hi = cx - split, cx + split
    row = gy * nx
    if wrap and lo < 0:
        return start[row], start[row + hi + 1], start[row + nx + lo], start[row + nx]
    if wrap and hi >= nx:
        return start[row + lo], start[row + nx], start[row], start[row + hi - nx + 1]
    return start[row + max(lo, 0)], start[row + min(hi, nx - 1) + 1], 0, 0


@njit(cache=True, inline="always")
def _stencil_rows(cy, ny, split, wrap):
    """The cell rows to visit: cy - split .. cy + split, wrapped or cut at the edges."""
    if wrap:
        return cy - split, cy + split + 1
    return max(cy - split, 0), min(cy + split + 1, ny)


@njit(cache=True, inline="always")
def _wrap_row(g, ny):
    """g mod ny for -ny <= g < 2 ny (an integer % per cell row cost 10 % of the search)."""
    if g < 0:
        return g + ny
    if g >= ny:
        return g - ny
    return g


@njit(cache=True, inline="always")
def _row_shifts(g, ny, lo_cell, period):
    """Image shifts (of the y of row g, of the x of a row's wrapped part) that turn a
    wrapped neighbour coordinate into the one nearest the particle: a periodic search
    then subtracts a constant per row part instead of a minimum image per candidate."""
    sy = 0.0
    if g < 0:
        sy = -period[1]
    elif g >= ny:
        sy = period[1]
    return sy, (-period[0] if lo_cell < 0 else period[0])


def _wraps(period, axis):
    """Whether a search's periodic box wraps ``axis`` (0 x, 1 y). For ``period`` None (an
    open search) a constant False in compiled code, so that the wrapped parts of the loops
    below compile away: the open and periodic searches are two signatures of one function,
    which numba caches as two keyed entries (docs/compiled-code.md), not two closures."""
    return period is not None and period[axis] > 0.0


@overload(_wraps, inline="always")
def _wraps_typed(period, axis):
    if isinstance(period, types.NoneType):
        return lambda period, axis: False
    return lambda period, axis: period[axis] > 0.0


def _row_parts(start, nx, ny, cx, g, split, period):
    """(a0, b0, a1, b1, sy, sx) of cell row g of a stencil: the slot ranges of the row
    (_stencil_row) and the image shifts of its y and of its wrapped part's x (_row_shifts);
    the row as it is and no shifts for an open search (``period`` None). Compiled code only."""
    raise NotImplementedError("_row_parts is used inside numba-compiled loops only")


@overload(_row_parts, inline="always")
def _row_parts_typed(start, nx, ny, cx, g, split, period):
    if isinstance(period, types.NoneType):
        def open_row(start, nx, ny, cx, g, split, period):
            a0, b0, _, _ = _stencil_row(start, nx, cx, g, split, False)
            return a0, b0, 0, 0, 0.0, 0.0
        return open_row

    def periodic_row(start, nx, ny, cx, g, split, period):
        a0, b0, a1, b1 = _stencil_row(start, nx, cx, _wrap_row(g, ny), split, period[0] > 0.0)
        sy, sx = _row_shifts(g, ny, cx - split, period)
        return a0, b0, a1, b1, sy, sx
    return periodic_row


@njit(cache=True, parallel=True)
def _count(xs, ys, radius, xmin, ymin, nx, ny, cellx, celly, start, order, ptr, split, period):
    """ptr[i + 1] = number of neighbours of particle i. The loop runs over sorted slots, so
    that consecutive iterations share their candidate cells; a row of cells is one
    contiguous slice of xs, ys (two where it wraps). ``period`` None: an open box."""
    n = xs.shape[0]
    r2max = radius * radius
    for si in prange(n):
        xi = xs[si]
        yi = ys[si]
        cx = _cell_of(xi, xmin, cellx, nx)
        cy = _cell_of(yi, ymin, celly, ny)
        k = 0
        g0, g1 = _stencil_rows(cy, ny, split, _wraps(period, 1))
        for g in range(g0, g1):
            a0, b0, a1, b1, sy, sx = _row_parts(start, nx, ny, cx, g, split, period)
            yy = yi - sy
            for s in range(a0, b0):
                dx = xi - xs[s]
                dy = yy - ys[s]
                k += dx * dx + dy * dy < r2max
            for s in range(a1, b1):  # the wrapped remainder of a periodic row (often empty)
                dx = xi - sx - xs[s]
                dy = yy - ys[s]
                k += dx * dx + dy * dy < r2max
        ptr[order[si] + 1] = k - 1  # minus the particle itself


@njit(cache=True, parallel=True)
def _fill(xs, ys, radius, xmin, ymin, nx, ny, cellx, celly, start, order, ptr, idx, split,
          period, chunks, scratch_len):
    """Write the neighbours of every particle into idx[ptr[i]:ptr[i + 1]]. Branch-free
    compaction into a per-chunk scratch row (store always, advance on a hit), then a copy."""
    n = xs.shape[0]
    r2max = radius * radius
    for c in prange(chunks):
        buf = np.empty(scratch_len, np.int64)
        for si in range(c * n // chunks, (c + 1) * n // chunks):
            xi = xs[si]
            yi = ys[si]
            cx = _cell_of(xi, xmin, cellx, nx)
            cy = _cell_of(yi, ymin, celly, ny)
            m = 0
            g0, g1 = _stencil_rows(cy, ny, split, _wraps(period, 1))
            for g in range(g0, g1):
                a0, b0, a1, b1, sy, sx = _row_parts(start, nx, ny, cx, g, split, period)
                yy = yi - sy
                for s in range(a0, b0):
                    dx = xi - xs[s]
                    dy = yy - ys[s]
                    buf[m] = s
                    m += (dx * dx + dy * dy < r2max) & (s != si)
                for s in range(a1, b1):
                    dx = xi - sx - xs[s]
                    dy = yy - ys[s]
                    buf[m] = s
                    m += dx * dx + dy * dy < r2max  # other cells: never si
            i = order[si]
            base = ptr[i]
            for q in range(m):
                idx[base + q] = order[buf[q]]


def build_csr(x, y, radius, box, split=CELL_SPLIT):
    """CSR neighbour arrays (ptr[n+1], idx[nnz]) of all pairs closer than radius.

    ``box`` = (x0, y0, Lx, Ly): an axis with L > 0 is periodic on [x0, x0 + L) and pairs
    are found across the seam (minimum image); L = 0 is an open axis. A periodic axis needs
    at least 2 split + 1 cells (L >= (2 split + 1) radius / split), checked by the caller.
    The open and the periodic search are two signatures of one compiled function (``period``
    None or an array), so a run compiles only the one it uses.
    """
    period = periodicity(box) if box[2] > 0.0 or box[3] > 0.0 else None
    return _build_csr(x, y, radius, box, period, split)


@njit(cache=True)
def _build_csr(x, y, radius, box, period, split):
    n = x.shape[0]
    xmin, ymin, nx, ny, cellx, celly, start, order, xs, ys = _bin_particles(
        x, y, radius / split, box)
    ptr = np.zeros(n + 1, np.int64)
    _count(xs, ys, radius, xmin, ymin, nx, ny, cellx, celly, start, order, ptr, split, period)
    for i in range(n):
        ptr[i + 1] += ptr[i]
    idx = np.empty(ptr[n], np.int64)
    # scratch: the most candidates a particle can have
    periodic = box[2] > 0.0 or box[3] > 0.0
    most = 0
    for gy in range(ny):
        for gx in range(nx):
            a = 0
            g0, g1 = _stencil_rows(gy, ny, split, box[3] > 0.0)
            for g in range(g0, g1):
                a0, b0, a1, b1 = _stencil_row(start, nx, gx, _wrap_row(g, ny) if periodic else g,
                                              split, box[2] > 0.0)
                a += b0 - a0 + b1 - a1
            most = max(most, a)
    _fill(xs, ys, radius, xmin, ymin, nx, ny, cellx, celly, start, order, ptr, idx, split,
          period, 64, most + 1)
    return ptr, idx


@njit(cache=True)
def periodicity(box):
    """(Lx, Ly, 1/Lx, 1/Ly) of a box (x0, y0, Lx, Ly), zeros for open axes: the argument
    every pair loop takes for kernels.min_image."""
    out = np.zeros(4)
    for a in range(2):
        if box[2 + a] > 0.0:
            out[a] = box[2 + a]
            out[2 + a] = 1.0 / box[2 + a]
    return out


@njit(cache=True, parallel=True)
def wrap_positions(pos, box):
    """Move positions (2, N) back into the periodic axes of box (x0, y0, Lx, Ly), in place."""
    for a in range(2):
        length = box[2 + a]
        if length > 0.0:
            lo = box[a]
            for i in prange(pos.shape[1]):
                pos[a, i] = lo + (pos[a, i] - lo) % length


@njit(cache=True, parallel=True)
def max_displacement(pos, ref, period):
    """max_i |pos_i - ref_i| [m] for (2, N) arrays, minimum image on periodic axes (a
    parallel max reduction, no temporaries)."""
    best = 0.0
    box = kernels.period_terms(period)
    for i in prange(pos.shape[1]):
        dx, dy, _ = kernels.pair(pos[0, i], pos[1, i], ref[0, i], ref[1, i], box)
        best = max(best, dx * dx + dy * dy)
    return math.sqrt(best)


@njit(cache=True, parallel=True)
def count_within(x, y, ptr, idx, period, radius):
    """Number of listed pairs (i, j) closer than radius (each ordered pair once)."""
    n = x.shape[0]
    counts = np.zeros(n, np.int64)
    r2 = radius * radius
    box = kernels.period_terms(period)
    for i in prange(n):
        c = 0
        for k in range(ptr[i], ptr[i + 1]):
            j = idx[k]
            dx, dy, _ = kernels.pair(x[i], y[i], x[j], y[j], box)
            if dx * dx + dy * dy < r2:
                c += 1
        counts[i] = c
    return counts.sum()


@njit(cache=True, parallel=True)
def split_rows(ptr, idx, nf):
    """Split a list over fluid + wall particles (fluid first, nf of them) into fluid->fluid,
    fluid->wall (wall indices from 0) and wall->fluid CSR lists; wall->wall pairs dropped."""
    n = ptr.shape[0] - 1
    nw = n - nf
    cff = np.zeros(nf + 1, np.int64)
    cfw = np.zeros(nf + 1, np.int64)
    cwf = np.zeros(nw + 1, np.int64)
    for i in prange(n):
        a = 0
        b = 0
        for k in range(ptr[i], ptr[i + 1]):
            if idx[k] < nf:
                a += 1
            else:
                b += 1
        if i < nf:
            cff[i + 1] = a
            cfw[i + 1] = b
        else:
            cwf[i - nf + 1] = a
    cff = np.cumsum(cff)
    cfw = np.cumsum(cfw)
    cwf = np.cumsum(cwf)
    iff = np.empty(cff[nf], np.int64)
    ifw = np.empty(cfw[nf], np.int64)
    iwf = np.empty(cwf[nw], np.int64)
    for i in prange(n):
        if i < nf:
            a = cff[i]
            b = cfw[i]
            for k in range(ptr[i], ptr[i + 1]):
                j = idx[k]
                if j < nf:
                    iff[a] = j
                    a += 1
                else:
                    ifw[b] = j - nf
                    b += 1
        else:
            a = cwf[i - nf]
            for k in range(ptr[i], ptr[i + 1]):
                j = idx[k]
                if j < nf:
                    iwf[a] = j
                    a += 1
    return cff, iff, cfw, ifw, cwf, iwf


class NeighborList:
    """CSR neighbour list with a Verlet skin, open or periodic.

    ``ptr``/``idx``: row i's neighbours are ``idx[ptr[i]:ptr[i+1]]`` (self excluded).
    ``box`` = (x0, y0, Lx, Ly) makes the axes with L > 0 periodic; ``period`` is what the
    pair loops take for the minimum image (kernels.period_terms): (Lx, Ly, 1/Lx, 1/Ly),
    or None for an open domain, so that the open pair loops compile without it.
    """

    def __init__(self, support: float, skin: float, box=None) -> None:
        if support <= 0 or skin < 0:
            raise ValueError("support must be > 0 and skin >= 0")
        self.support, self.skin = support, skin
        self.box = np.zeros(4) if box is None else np.asarray(box, dtype=np.float64)
        radius = support + skin
        for a, name in ((0, "x"), (1, "y")):
            length = self.box[2 + a]
            if length > 0 and length < (2 * CELL_SPLIT + 1) * radius / CELL_SPLIT:
                raise ValueError(
                    f"periodic box length L{name} = {length:g} m is too small for the kernel "
                    f"support: need L >= {(2 * CELL_SPLIT + 1) / CELL_SPLIT:g} x (2h + skin) = "
                    f"{(2 * CELL_SPLIT + 1) * radius / CELL_SPLIT:g} m")
        self.periodic = bool(self.box[2:].any())
        self.period = periodicity(self.box) if self.periodic else None
        self.ptr = self.idx = self._ref = None
        #: the walls (api.WallParticles) of the last update, and their lists: fluid row i's
        #: wall neighbours are wall_idx[wall_ptr[i]:wall_ptr[i+1]], wall w's fluid neighbours
        #: fluid_idx[fluid_ptr[w]:fluid_ptr[w+1]]
        self.walls = None
        self.wall_ptr = self.wall_idx = self.fluid_ptr = self.fluid_idx = None
        self._wall_ref = None
        self.builds = 0

    def update(self, pos: np.ndarray, walls=None) -> "NeighborList":
        """Rebuild if some particle (fluid or wall) moved more than skin/2 since the last
        build. ``walls`` (api.WallParticles) is remembered: later calls may omit it."""
        if walls is not None:
            self.walls = walls
        w = self.walls
        if self._ref is None or self._ref.shape != pos.shape or \
                max_displacement(pos, self._ref, self.period) > 0.5 * self.skin or \
                (w is not None and max_displacement(w.pos, self._wall_ref, self.period)
                 > 0.5 * self.skin):
            self.rebuild(pos)
        return self

    def rebuild(self, pos: np.ndarray, walls=None) -> "NeighborList":
        if walls is not None:
            self.walls = walls
        if not np.isfinite(pos).all():
            bad = np.flatnonzero(~np.isfinite(pos).all(axis=0))
            raise Diverged(f"non-finite positions of {bad.size} of {pos.shape[1]} particle(s) "
                           f"in a neighbour search, the first particle {bad[0]}")
        nf = pos.shape[1]
        w = self.walls
        every = pos if w is None else np.concatenate([pos, w.pos], axis=1)
        lo, hi = every.min(axis=1), every.max(axis=1)
        cells = np.prod((hi - lo) / (self.support + self.skin) + 1.0)
        if cells > 64 * every.shape[1] + 1e6:  # particles flung far apart: the grid would explode
            raise Diverged(f"particles spread over {cells:.3g} cells")
        ptr, idx = build_csr(every[0], every[1], self.support + self.skin, self.box)
        if ptr[-1] > MAX_MEAN_NEIGHBORS * every.shape[1]:
            raise Diverged(f"particles clustered: {ptr[-1] / every.shape[1]:.0f} neighbours "
                           "per particle on average")
        if w is None:
            self.ptr, self.idx = ptr, idx
        else:
            (self.ptr, self.idx, self.wall_ptr, self.wall_idx, self.fluid_ptr,
             self.fluid_idx) = split_rows(ptr, idx, nf)
            self._wall_ref = w.pos.copy()
        self._ref = pos.copy()
        self.builds += 1
        return self

    @property
    def wall_terms(self):
        """(x_w, y_w, V_w, wall_ptr, wall_idx): what every kernel sum over a fluid particle's
        neighbours takes besides the fluid ones; None without walls, which the compiled
        loops turn into no code at all (kernel_sums.wall_sums)."""
        w = self.walls
        if w is None:
            return None
        return w.pos[0], w.pos[1], w.vol, self.wall_ptr, self.wall_idx

    def wrap(self, pos: np.ndarray) -> None:
        """Move positions back into the periodic box, in place (nothing when open)."""
        if self.periodic:
            wrap_positions(pos, self.box)

    @property
    def n_pairs(self) -> int:
        return int(self.ptr[-1])
