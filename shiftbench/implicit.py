"""Implicit iterative particle shifting: the core the implicit shifting plugins share (global,
localized and diagonal; docs/equations.md §6).

Each outer iteration drives grad C towards zero on an active set A by solving

    K d = -grad C,   K_ii = V_i beta I,   K_ij = -V_j H_ij  (j in A, r_ij < 2h)

(the Rastelli et al., CMAME 393 (2022) 114716 operator as read in docs/equations.md §6.1), in
the symmetric form Ht y = -grad C, d_i = y_i / V_i, where Ht = [-H(x_i - x_j)] is
symmetric positive definite (Wendland C2 is a positive-definite function). Ht is
assembled in numba straight into BSR arrays (2x2 blocks) and solved with conjugate
gradients. The outer loop (NIIPS paper, Algorithm 1, with the loop condition read as
docs/equations.md §6.3 proposes) runs while L_inf(h |grad C|) over A > threshold AND the
accumulated shift is below the cap; an iteration that raises L_inf ends it too. Each call
reports why it stopped (``stop_<reason>``).

Free-surface handling (docs/equations.md §6.5), parameter ``free_surface``:
``literal``   surface particles fixed, their neighbours treated as interior (the paper);
``project``   (a) tangential projection of grad C for particles within 2h of the surface;
``band``      (b) particles with lambda <= 0.75 are fixed as well;
``reference`` (c) grad C minus the truncation gradient of an ideal half-plane lattice at
              the particle's depth below the surface (along its normal); with
              ``reference_at_walls = project``, (a) where a wall lies within 2h (there the
              support is no half-plane).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from shiftbench import kernels
from shiftbench.api import Parameter, Shifter, ShiftResult
from shiftbench.sph.field_correction import TAYLOR_CORRECTION
from shiftbench.sph.kernel_sums import FAST, grad_concentration
from shiftbench.sph.surface import mark_support

FREE_SURFACE_MODES = ("literal", "project", "band", "reference")
#: why an outer loop stopped (diagnostics stop_<reason>: 1 for the reason of this call):
#: L_inf at or below the threshold (or nothing to solve), the cap reached, an iteration that
#: raised L_inf, the iteration limit
STOP_REASONS = ("threshold", "cap", "no_decrease", "max_outer")
LAMBDA_BAND = 0.75

# -- assembly and conjugate gradients ---------------------------------------------------------


@njit(cache=True, parallel=True)
def _count_blocks(x, y, ptr, idx, period, h, rows, slot, counts):
    support2 = 4.0 * h * h
    box = kernels.period_terms(period)
    for a in prange(rows.shape[0]):
        i = rows[a]
        c = 1
        for k in range(ptr[i], ptr[i + 1]):
            j = idx[k]
            rx, ry, _ = kernels.pair(x[i], y[i], x[j], y[j], box)
            if slot[j] >= 0 and rx ** 2 + ry ** 2 < support2:
                c += 1
        counts[a] = c


@njit(cache=True, parallel=True)
def _fill_blocks(x, y, ptr, idx, period, h, rows, slot, indptr, indices, data):
    beta = -kernels.d2w(0.0, h)
    support2 = 4.0 * h * h
    box = kernels.period_terms(period)
    for a in prange(rows.shape[0]):
        i = rows[a]
        b = indptr[a]
        indices[b] = a
        data[b, 0] = beta
        data[b, 1] = 0.0
        data[b, 2] = beta
        for k in range(ptr[i], ptr[i + 1]):
            j = idx[k]
            rx, ry, _ = kernels.pair(x[i], y[i], x[j], y[j], box)
            if slot[j] >= 0 and rx * rx + ry * ry < support2:
                b += 1
                hxx, hxy, hyy = kernels.hessian(rx, ry, h)
                indices[b] = slot[j]
                data[b, 0] = -hxx
                data[b, 1] = -hxy
                data[b, 2] = -hyy


def assemble(pos, neighbors, h, rows):
    """Block-CSR arrays (indptr, indices, data[nnzb, 3]) of Ht = [-H(x_i - x_j)] over ``rows``.

    Block row a is particle rows[a]; its diagonal block beta I comes first. The 2x2 blocks
    are symmetric and stored as (xx, xy, yy), the column indices as int32: the CG mat-vec
    streams the matrix from memory every iteration, 28 bytes a block instead of 40.
    """
    n = pos.shape[1]
    slot = np.full(n, -1, np.int64)
    slot[rows] = np.arange(rows.shape[0])
    counts = np.empty(rows.shape[0], np.int64)
    _count_blocks(pos[0], pos[1], neighbors.ptr, neighbors.idx, neighbors.period, h, rows, slot,
                  counts)
    indptr = np.zeros(rows.shape[0] + 1, np.int64)
    np.cumsum(counts, out=indptr[1:])
    indices = np.empty(indptr[-1], np.int32)
    data = np.empty((indptr[-1], 3))
    _fill_blocks(pos[0], pos[1], neighbors.ptr, neighbors.idx, neighbors.period, h, rows, slot,
                 indptr, indices, data)
    return indptr, indices, data


@njit(cache=True, parallel=True, fastmath=FAST)
def bsr_matvec(indptr, indices, data, v, out):
    """out = A v for the symmetric-block CSR matrix of :func:`assemble`; v and out are (m, 2).
    Returns v . out."""
    dot = 0.0
    for a in prange(indptr.shape[0] - 1):
        s0 = 0.0
        s1 = 0.0
        for b in range(indptr[a], indptr[a + 1]):
            c = indices[b]
            s0 += data[b, 0] * v[c, 0] + data[b, 1] * v[c, 1]
            s1 += data[b, 1] * v[c, 0] + data[b, 2] * v[c, 1]
        out[a, 0] = s0
        out[a, 1] = s1
        dot += v[a, 0] * s0 + v[a, 1] * s1
    return dot


@njit(cache=True, parallel=True, fastmath=FAST)
def _cg_step(x, r, p, ap, alpha):
    """x += alpha p, r -= alpha ap; returns r . r."""
    rr = 0.0
    for a in prange(x.shape[0]):
        for c in range(2):
            x[a, c] += alpha * p[a, c]
            r[a, c] -= alpha * ap[a, c]
            rr += r[a, c] * r[a, c]
    return rr


@njit(cache=True, parallel=True)
def _cg_direction(p, r, beta):
    """p = r + beta p."""
    for a in prange(p.shape[0]):
        p[a, 0] = r[a, 0] + beta * p[a, 0]
        p[a, 1] = r[a, 1] + beta * p[a, 1]


@njit(cache=True)
def cg(indptr, indices, data, rhs, rtol, maxiter):
    """Conjugate gradients for the SPD block system A x = rhs (m, 2) from x = 0, fused
    vector updates, no temporaries inside the iteration.

    Returns (x, iterations, relative residual |r| / |rhs|)."""
    bnorm = math.sqrt(np.sum(rhs * rhs))
    x = np.zeros_like(rhs)
    if bnorm == 0.0:
        return x, 0, 0.0
    r = rhs.copy()
    p = r.copy()
    ap = np.empty_like(rhs)
    rr = np.sum(r * r)
    stop = (rtol * bnorm) ** 2
    it = 0
    while it < maxiter and rr > stop:
        alpha = rr / bsr_matvec(indptr, indices, data, p, ap)
        rr_new = _cg_step(x, r, p, ap, alpha)
        _cg_direction(p, r, rr_new / rr)
        rr = rr_new
        it += 1
    return x, it, math.sqrt(rr) / bnorm


# -- the cap on the accumulated shift ---------------------------------------------------------


@njit(cache=True)
def increment_scale(s, d, cap):
    """Per particle, the largest lam in [0, 1] with |s_i + lam d_i| <= cap; s, d (2, m)."""
    m = s.shape[1]
    lam = np.ones(m)
    for a in range(m):
        dd = d[0, a] ** 2 + d[1, a] ** 2
        if dd == 0.0:
            continue
        sd = s[0, a] * d[0, a] + s[1, a] * d[1, a]
        ss = s[0, a] ** 2 + s[1, a] ** 2
        if ss + 2.0 * sd + dd <= cap * cap:
            continue
        disc = max(sd * sd - dd * (ss - cap * cap), 0.0)
        lam[a] = max((-sd + math.sqrt(disc)) / dd, 0.0)
    return lam


# -- (c): truncation gradient of an ideal half-plane lattice ----------------------------------


def half_plane_reference(dx: float, h: float, layers: int = 6) -> np.ndarray:
    """|h grad C| / h [1/m] of a perfect square half-plane lattice at depths (k + 1/2) dx,
    k = 0 .. layers-1 (the truncation gradient; it points inward, against the normal)."""
    from shiftbench.neighbors import NeighborList
    width = 40
    i, j = np.meshgrid(np.arange(width), np.arange(layers + 6))
    pos = np.stack([i.ravel() * dx, -(j.ravel() + 0.5) * dx])
    vol = np.full(pos.shape[1], dx * dx)
    nl = NeighborList(kernels.SUPPORT * h, 0.0).rebuild(pos)
    rows = np.flatnonzero((i.ravel() == width // 2) & (j.ravel() < layers))
    g = np.empty((2, rows.shape[0]))
    grad_concentration(pos[0], pos[1], vol, nl.ptr, nl.idx, nl.period, nl.wall_terms, h, rows,
                       g)
    order = np.argsort(j.ravel()[rows])
    return np.abs(g[1, order])


# -- the shifters' common part ----------------------------------------------------------------

IMPLICIT_PARAMETERS = {
    "threshold": Parameter(0.01, "-", "target L_inf(h |grad C|) over the active set", low=0.0,
                           low_open=True),
    "cap": Parameter(0.05, "dx", "maximum accumulated shift per time step, 0 = none", low=0.0),
    "cap_mode": Parameter("particle", "-",
                          "the increment that would take a particle past the cap: clamped for "
                          "that particle only (particle), or scaled as a whole (global); either "
                          "way the loop then ends (Algorithm 1); docs/equations.md §6.3",
                          choices=("particle", "global")),
    "max_outer": Parameter(20, "-", "maximum outer iterations per call", low=1),
    "on_rise": Parameter("continue", "-", "an outer iteration that raises L_inf: the loop "
                         "goes on (continue, Algorithm 1 as written) or ends (stop, our "
                         "safeguard); docs/equations.md §6.3", choices=("continue", "stop")),
    "free_surface": Parameter("literal", "-", "free-surface treatment (docs/equations.md §6.5)",
                              choices=FREE_SURFACE_MODES),
    "surface_detector": Parameter("marrone", "-", "free-surface detector", choices=("marrone", "lambda")),
    "reference_at_walls": Parameter("half_plane", "-", "free_surface = reference next to a wall "
                                    "(within 2h): the half-plane gradient as elsewhere, or the "
                                    "projection of 'project' (docs/equations.md §6.5)",
                                    choices=("half_plane", "project")),
    "taylor_correction": TAYLOR_CORRECTION,
}


class ImplicitShifter(Shifter):
    """Outer iterations of implicit shifting; subclasses choose the active set and the solve.

    ``localized``: the active set is Algorithm 1's flagged set (else every free particle);
    re-flagged after every outer iteration if the parameter ``rebuild`` is true.
    ``diagonal``: the CG solve is replaced by d = -omega grad C / (beta V) (docs/equations.md §6.4),
    with the parameter ``omega``.
    """

    localized = False
    diagonal = False
    supports = ("periodic", "walls")  # the block assembly and kernel sums take both
    free_surface_treatment = "excluded"  # surface particles are never in the system
    parameters = {**IMPLICIT_PARAMETERS,
                  "cg_rtol": Parameter(1e-6, "-", "CG relative residual tolerance", low=0.0,
                                       low_open=True),
                  "cg_maxiter": Parameter(200, "-", "CG iteration limit", low=1)}

    def shift_cap(self) -> float | None:
        return self.params["cap"] or None

    def surface_treatment(self) -> str:
        # free_surface=project keeps the tangential part next to the surface
        return "tangential" if self.free_surface == "project" else "excluded"

    def setup(self, case, solver) -> None:
        self.g_ref = (half_plane_reference(case.dx, case.h)
                      if self.free_surface == "reference" else None)

    # ------------------------------------------------------------------------------------------
    def _mitigate(self, g, rows, surface, near, depth, walled):
        """Apply the free-surface treatment to grad C (2, len(rows)) in place; returns g.
        ``walled`` (N,) bool or None: particles with a wall within 2h, where ``reference``
        projects (reference_at_walls = project; docs/equations.md §6.5)."""
        mode = self.free_surface
        if mode == "project":
            _project(g, near[rows], rows, surface.normal)
        elif mode == "reference":
            sel = near[rows]
            if walled is not None:
                _project(g, sel & walled[rows], rows, surface.normal)
                sel &= ~walled[rows]
            k = np.clip(depth[rows[sel]], 0, self.g_ref.shape[0] - 1)
            # the lattice truncation gradient points inward (-n): remove it
            g[:, sel] += self.g_ref[k] * surface.normal[:, rows[sel]]
        return g

    def _rhs(self, x, vol, nl, h, rows, surface, near, depth, walled):
        """grad C on rows at positions x, with the free-surface treatment applied."""
        g = np.empty((2, rows.shape[0]))
        grad_concentration(x[0], x[1], vol, nl.ptr, nl.idx, nl.period, nl.wall_terms, h, rows,
                       g)
        return self._mitigate(g, rows, surface, near, depth, walled)

    def shift(self, state, ctx) -> ShiftResult:
        h, dx = ctx.h, ctx.dx
        surface = ctx.surface(self.surface_detector)
        excluded = surface.free_surface.copy()
        if self.free_surface == "band":
            excluded |= surface.lam <= LAMBDA_BAND
        near = depth = None
        if self.free_surface in ("project", "reference"):
            near = surface.near
        walled = None
        if self.free_surface == "reference":
            depth = _depth_layers(state.pos, ctx.neighbors, dx, surface.free_surface, near)
            if self.reference_at_walls == "project":
                walled = _wall_within(state.pos, ctx.neighbors, h, near)
        vol = state.volume
        x = state.pos.copy()
        nl = ctx.neighbors
        free = np.flatnonzero(~excluded)

        # grad C at the current positions: the free-surface detector's kernel sums have it
        g = self._mitigate(surface.gradc[:, free], free, surface, near, depth, walled)
        hg = h * np.hypot(g[0], g[1])
        if self.localized:
            rows = self._flags(x, nl, h, free, hg, excluded)
            at = np.searchsorted(free, rows)  # rows is a subset of free, both sorted
            g, hg = g[:, at], hg[at]
        else:
            rows = free
        err_before = float(hg.max()) if rows.size else 0.0
        over = int(np.count_nonzero(hg > self.threshold))  # Algorithm 1's triggers (line 8)
        s = np.zeros((2, rows.shape[0]))
        cap = self.cap * dx if self.cap > 0 else np.inf
        outer = cg_iters = 0
        residual = 0.0
        flagged = np.zeros(state.n, np.bool_)
        flagged[rows] = True
        err = err_before
        stop = None
        while stop is None:
            # Algorithm 1, line 12 (with "<" for the cap, docs/equations.md §6.3)
            if not rows.size or err <= self.threshold:
                stop = "threshold"
            elif np.sqrt((s * s).sum(axis=0)).max(initial=0.0) >= cap * (1 - 1e-12):
                stop = "cap"
            elif outer >= self.max_outer:
                stop = "max_outer"
            if stop is not None:
                break
            # C order whichever solve made it: increment_scale compiles for one layout only
            d = np.ascontiguousarray(self._solve(x, vol[rows], nl, h, rows, g, ctx))
            if np.isfinite(cap):
                lam = increment_scale(s, d, cap)
                d *= lam if self.cap_mode == "particle" else lam.min()
            s += d
            x[:, rows] += d
            outer += 1
            cg_iters += self._last_iters
            residual = self._last_residual
            nl = nl.update(x)
            if self.localized and self.params.get("rebuild", False):
                g_free = self._rhs(x, vol, nl, h, free, surface, near, depth, walled)
                new_rows = self._flags(x, nl, h, free, h * np.hypot(*g_free), excluded)
                s = _regrid(s, rows, new_rows, state.n)
                rows = new_rows
                flagged[rows] = True
            g = self._rhs(x, vol, nl, h, rows, surface, near, depth, walled)
            hg = h * np.hypot(g[0], g[1])
            err, err_previous = (float(hg.max()) if rows.size else 0.0), err
            if err > err_previous and err > self.threshold and self.on_rise == "stop":
                stop = "no_decrease"  # the iteration made L_inf worse: more would not help
        dr = np.zeros((2, state.n))
        dr[:, rows] = s
        return ShiftResult(
            displacement=dr, flagged=flagged, iterations=outer, system_size=2 * int(rows.size),
            residual=residual, correct_fields=self.taylor_correction,
            extra={"flagged_count": float(flagged.sum()), "system_fraction": rows.size / state.n,
                   "over_threshold_fraction": over / state.n,
                   **{f"stop_{r}": float(stop == r) for r in STOP_REASONS},
                   "cg_iterations": float(cg_iters), "linf_before": err_before,
                   "linf_after": err, "max_accumulated_over_dx":
                       float(np.sqrt((s * s).sum(axis=0)).max(initial=0.0)) / dx})

    def _flags(self, x, nl, h, free, hg_free, excluded):
        out = np.zeros(x.shape[1], np.bool_)
        # Algorithm 1, lines 7-11: the triggers and their neighbours, surface/walls excluded
        mark_support(x[0], x[1], nl.ptr, nl.idx, nl.period, h, free[hg_free > self.threshold],
                     excluded, out)
        return np.flatnonzero(out)

    def _solve(self, x, vol_rows, nl, h, rows, g, ctx):
        """d (2, m) with K d = -grad C on rows (CG), or the diagonal update."""
        if self.diagonal:
            self._last_iters, self._last_residual = 0, 0.0
            return -self.omega * g / (-kernels.d2w(0.0, h) * vol_rows)
        with ctx.timer("implicit_assembly"):
            indptr, indices, data = assemble(x, nl, h, rows)
        with ctx.timer("implicit_solve"):
            y, it, res = cg(indptr, indices, data, np.ascontiguousarray(-g.T), self.cg_rtol,
                            self.cg_maxiter)
        self._last_iters, self._last_residual = it, res
        return y.T / vol_rows


def _project(g, sel, rows, normal):
    """Remove the normal component of g (2, len(rows)) on the rows selected by sel."""
    n = normal[:, rows[sel]]
    g[:, sel] -= (g[:, sel] * n).sum(axis=0) * n


@njit(cache=True, parallel=True)
def _wall_within_kernel(x, y, period, wx, wy, wptr, widx, h, rows, out):
    box = kernels.period_terms(period)
    support2 = 4.0 * h * h
    for a in prange(rows.shape[0]):
        i = rows[a]
        for k in range(wptr[i], wptr[i + 1]):
            w = widx[k]
            rx, ry, _ = kernels.pair(x[i], y[i], wx[w], wy[w], box)
            if rx * rx + ry * ry < support2:
                out[i] = True
                break


def _wall_within(pos, nl, h, near):
    """bool (N,): ``near`` particles with a wall particle within 2h; None without walls."""
    terms = nl.wall_terms
    if terms is None:
        return None
    wx, wy, _, wptr, widx = terms
    out = np.zeros(pos.shape[1], np.bool_)
    _wall_within_kernel(pos[0], pos[1], nl.period, wx, wy, wptr, widx, h, np.flatnonzero(near),
                        out)
    return out


def _regrid(s, rows, new_rows, n):
    """Carry the accumulated shift from one active set to another."""
    full = np.zeros((2, n))
    full[:, rows] = s
    return full[:, new_rows]


@njit(cache=True, parallel=True)
def _depth_kernel(x, y, ptr, idx, period, fs, dx, rows, out):
    box = kernels.period_terms(period)
    for a in prange(rows.shape[0]):
        i = rows[a]
        best = 1e300
        for k in range(ptr[i], ptr[i + 1]):
            j = idx[k]
            if fs[j]:
                rx, ry, _ = kernels.pair(x[i], y[i], x[j], y[j], box)
                best = min(best, rx ** 2 + ry ** 2)
        # layer 1 at least: a non-surface particle closer than dx/2 to a surface particle is
        # a second-layer particle out of place, not part of the surface layer
        out[i] = max(int(math.floor(math.sqrt(best) / dx + 0.5)), 1) if best < 1e300 else 1 << 30


def _depth_layers(pos, nl, dx, fs, near):
    """Layer index below the surface on the ``near`` particles: k = about k dx from the
    nearest surface particle, at least 1 (0 on the surface, a large number elsewhere)."""
    out = np.full(pos.shape[1], 1 << 30, np.int64)
    out[fs] = 0
    _depth_kernel(pos[0], pos[1], nl.ptr, nl.idx, nl.period, fs, dx, np.flatnonzero(near), out)
    return out


def _system_check():
    """The implicit shifters' block assembly and CG on a jittered patch: the blocks against
    their Python source, the CG solution against a dense solve of the same system."""
    from shiftbench.selfcheck import (patch_neighbors, python_reference, require_compiled,
                                      sample_patch)
    require_compiled(_fill_blocks)
    require_compiled(cg)
    pos, h = sample_patch()
    nl = patch_neighbors(pos, h)
    rows = np.arange(0, pos.shape[1], 2)
    indptr, indices, data = assemble(pos, nl, h, rows)
    slot = np.full(pos.shape[1], -1, np.int64)
    slot[rows] = np.arange(rows.shape[0])
    got, expected = python_reference(_fill_blocks, [pos[0], pos[1], nl.ptr, nl.idx, nl.period, h,
                                                    rows, slot, indptr, indices, data], (10,))
    m = rows.shape[0]
    dense = np.zeros((2 * m, 2 * m))
    for a in range(m):
        for b in range(indptr[a], indptr[a + 1]):
            xx, xy, yy = data[b]
            c = indices[b]
            dense[2 * a:2 * a + 2, 2 * c:2 * c + 2] = ((xx, xy), (xy, yy))
    rhs = np.random.default_rng(7).standard_normal((m, 2))
    x, _, _ = cg(indptr, indices, data, rhs, 1e-13, 1000)
    return got + [x], expected + [np.linalg.solve(dense, rhs.ravel()).reshape(m, 2)]


def compiled_checks():
    from shiftbench.selfcheck import CompiledCheck
    return [CompiledCheck("implicit system: blocks and CG", _system_check)]
