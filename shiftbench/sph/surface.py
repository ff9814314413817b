"""Free-surface detection and normals (docs/equations.md §3).

``marrone``: Marrone et al., "Fast free-surface detection and level-set function
definition in SPH solvers", JCP 229 (2010) 3652. lambda <= 0.2 is surface,
lambda > 0.75 interior, in between the "umbrella" scan region around
T_i = x_i + h n_i decides. ``lambda``: the cheaper lambda-only rule,
surface iff lambda < 0.55.
Normals: n_i = -L_i grad C_i / |L_i grad C_i| (outward unit vector).
"""
import functools
from dataclasses import dataclass

import numpy as np
from numba import njit, prange, types
from numba.extending import overload

from shiftbench import kernels
from shiftbench.sph.kernel_sums import kernel_sums, outward_normal

METHODS = ("marrone", "lambda")
LAMBDA_SURFACE = 0.2      # Marrone: surely free surface at or below
LAMBDA_INTERIOR = 0.75    # Marrone: surely interior above
LAMBDA_ONLY_SURFACE = 0.55  # lambda-only rule threshold


@dataclass
class SurfaceInfo:
    """Kernel sums and the free-surface classification at one instant."""

    free_surface: np.ndarray  #: bool (N,)
    normal: np.ndarray        #: (2, N) outward unit normal (zero where undefined)
    lam: np.ndarray           #: (N,) smallest eigenvalue of the renormalisation matrix
    c: np.ndarray             #: (N,) concentration C_i
    gradc: np.ndarray         #: (2, N) grad C_i [1/m]
    lmat: np.ndarray          #: (3, N) L_i = M_i^{-1} as (xx, xy, yy)
    _where: tuple = ()        #: (x, y, ptr, idx, period, h) for the lazily computed ``near``

    @functools.cached_property
    def near(self) -> np.ndarray:
        """bool (N,): not free-surface, but within 2h of a free-surface particle (one
        neighbour sweep, done only when asked for)."""
        x, y, ptr, idx, period, h = self._where
        out = np.zeros(x.shape[0], np.bool_)
        mark_support(x, y, ptr, idx, period, h, np.flatnonzero(self.free_surface),
                     self.free_surface, out)
        return out


@njit(cache=True, parallel=True)
def normals(gradc, lmat, out):
    for i in prange(gradc.shape[1]):
        out[0, i], out[1, i] = outward_normal(lmat[0, i], lmat[1, i], lmat[2, i], gradc[0, i],
                                              gradc[1, i])


def _wall_in_scan(walls, i, xi, yi, px, py, nx, ny, tx, ty, box, h):
    """True if a wall neighbour of fluid particle i lies in its scan region (centre (px, py),
    normal (nx, ny)); compiled code only, False and no code for walls None."""
    raise NotImplementedError("_wall_in_scan is used inside numba-compiled loops only")


@overload(_wall_in_scan, inline="always")
def _wall_in_scan_typed(walls, i, xi, yi, px, py, nx, ny, tx, ty, box, h):
    if isinstance(walls, types.NoneType):
        return lambda walls, i, xi, yi, px, py, nx, ny, tx, ty, box, h: False

    def impl(walls, i, xi, yi, px, py, nx, ny, tx, ty, box, h):
        wx, wy, _, wptr, widx = walls
        for k in range(wptr[i], wptr[i + 1]):
            j = widx[k]
            rx, ry, _ = kernels.pair(wx[j], wy[j], xi, yi, box)
            r2 = rx * rx + ry * ry
            if r2 >= 4.0 * h * h:
                continue
            ax, ay, _ = kernels.pair(wx[j], wy[j], px, py, box)
            if r2 >= 2.0 * h * h:  # as for fluid neighbours: disc, or the rotated square
                inside = ax * ax + ay * ay < h * h
            else:
                inside = abs(nx * ax + ny * ay) + abs(tx * ax + ty * ay) < h
            if inside:
                return True
        return False
    return impl


@njit(cache=True, parallel=True)
def marrone_scan(x, y, ptr, idx, period, walls, h, lam, normal, out):
    """Marrone's lambda pre-filter plus umbrella scan; writes the bool mask ``out``. Wall
    particles (``walls``: NeighborList.wall_terms, None without) fill the scan region like
    fluid ones."""
    n = x.shape[0]
    box = kernels.period_terms(period)
    support2 = 4.0 * h * h
    for i in prange(n):
        if lam[i] <= LAMBDA_SURFACE:
            out[i] = True
            continue
        if lam[i] > LAMBDA_INTERIOR:
            out[i] = False
            continue
        nx, ny = normal[0, i], normal[1, i]
        tx, ty = -ny, nx
        px = x[i] + h * nx
        py = y[i] + h * ny
        surface = True
        for k in range(ptr[i], ptr[i + 1]):
            j = idx[k]
            rx, ry, _ = kernels.pair(x[j], y[j], x[i], y[i], box)
            r2 = rx * rx + ry * ry
            if r2 >= support2:
                continue
            ax, ay, _ = kernels.pair(x[j], y[j], px, py, box)
            if r2 >= 2.0 * h * h:  # r_ij >= sqrt(2) h: disc of radius h around T_i
                inside = ax * ax + ay * ay < h * h
            else:  # closer neighbours: the rotated square |n.a| + |tau.a| < h
                inside = abs(nx * ax + ny * ay) + abs(tx * ax + ty * ay) < h
            if inside:
                surface = False
                break
        if surface and _wall_in_scan(walls, i, x[i], y[i], px, py, nx, ny, tx, ty, box, h):
            surface = False
        out[i] = surface


@njit(cache=True, parallel=True)
def mark_support(x, y, ptr, idx, period, h, triggers, excluded, out):
    """out[i] = True for every trigger i and every particle within 2h of one, unless
    excluded[i]; ``out`` comes in zeroed and ``triggers`` is an index array.

    Loops over the triggers only (the lists are symmetric), so its cost follows their
    number: a few per cent of the particles for L-NIIPS (NIIPS paper, Algorithm 1) and
    for the band next to the free surface. Concurrent writes all store True."""
    support2 = 4.0 * h * h
    box = kernels.period_terms(period)
    for a in prange(triggers.shape[0]):
        i = triggers[a]
        if not excluded[i]:
            out[i] = True
        for k in range(ptr[i], ptr[i + 1]):
            j = idx[k]
            rx, ry, _ = kernels.pair(x[i], y[i], x[j], y[j], box)
            if not excluded[j] and rx ** 2 + ry ** 2 < support2:
                out[j] = True


def detect_surface(state, neighbors, h, method="marrone") -> SurfaceInfo:
    """Classify particles at the current positions; see module docstring."""
    if method not in METHODS:
        raise ValueError(f"unknown free-surface method '{method}' (known: {', '.join(METHODS)})")
    c, gradc, lmat, lam = kernel_sums(state, neighbors, h)
    normal = np.empty_like(gradc)
    normals(gradc, lmat, normal)
    if method == "marrone":
        fs = np.empty(state.n, np.bool_)
        marrone_scan(state.data[0], state.data[1], neighbors.ptr, neighbors.idx, neighbors.period,
                     neighbors.wall_terms, h, lam, normal, fs)
    else:
        fs = lam < LAMBDA_ONLY_SURFACE
    return SurfaceInfo(fs, normal, lam, c, gradc, lmat,
                       (state.data[0], state.data[1], neighbors.ptr, neighbors.idx,
                        neighbors.period, h))
