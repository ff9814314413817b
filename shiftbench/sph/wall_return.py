"""Fluid that crossed a wall face is put back (docs/equations.md §9.6).

Each wall particle stands for the square lattice cell it fills (side sqrt(V_w)); the solid is
the union of those cells and its faces are the cell sides with no wall cell behind them
(``exposed_faces``). A fluid particle found inside a wall cell is mirrored back through the
nearest exposed side of that cell, and the part of its velocity relative to the wall that
points into the wall is removed (an inelastic contact). Applied after every solver step and to
every shift, so that a particle is caught within the first cell it enters (a step moves a
particle by |u| dt ~ 0.1-0.3 dx). This is our safeguard, not Adami et al.'s boundary
condition: the count of returned particles is reported so that how often the boundary
condition alone would have let fluid through stays visible.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

from shiftbench import kernels

#: bits of ``exposed_faces``: the side of a wall cell facing +x, -x, +y, -y has no wall cell
PLUS_X, MINUS_X, PLUS_Y, MINUS_Y = 1, 2, 4, 8


def exposed_faces(walls) -> np.ndarray:
    """(Nw,) int8 bit masks: which sides of each wall particle's cell face no other cell of
    its body (the walls' positions at rest, cells of side sqrt(V_w) on each body's lattice)."""
    out = np.zeros(walls.n, np.int8)
    side = np.sqrt(walls.vol)
    for b in range(len(walls.bodies)):
        sel = np.flatnonzero(walls.body == b)
        if sel.size == 0:
            continue
        a = side[sel[0]]
        ij = np.rint((walls.pos0[:, sel] - walls.pos0[:, sel[:1]]) / a).astype(np.int64)
        span = int(np.abs(ij).max()) + 2
        key = lambda i, j: (i + span) * (4 * span) + (j + span)  # noqa: E731
        cells = np.unique(key(ij[0], ij[1]))
        for bit, (di, dj) in ((PLUS_X, (1, 0)), (MINUS_X, (-1, 0)), (PLUS_Y, (0, 1)),
                              (MINUS_Y, (0, -1))):
            free = ~np.isin(key(ij[0] + di, ij[1] + dj), cells)
            out[sel[free]] |= bit
    return out


@njit(cache=True, parallel=True)
def _return_particles(data, period, wx, wy, wvol, wvel, exposed, wptr, widx, velocities,
                      returned):
    """Mirror every fluid particle inside a wall cell back through that cell's nearest
    exposed side; with ``velocities`` also remove its inward velocity relative to the wall.
    returned[i] = 1 where particle i was moved (no exposed side: left as it is, 0)."""
    x, y = data[0], data[1]
    box = kernels.period_terms(period)
    for i in prange(x.shape[0]):
        returned[i] = 0
        for k in range(wptr[i], wptr[i + 1]):
            w = widx[k]
            half = 0.5 * np.sqrt(wvol[w])
            rx, ry, _ = kernels.pair(x[i], y[i], wx[w], wy[w], box)
            if abs(rx) >= half or abs(ry) >= half:
                continue
            e = exposed[w]
            best = 4.0 * half
            face = 0
            if e & 1 and half - rx < best:
                best, face = half - rx, 1
            if e & 2 and half + rx < best:
                best, face = half + rx, 2
            if e & 4 and half - ry < best:
                best, face = half - ry, 4
            if e & 8 and half + ry < best:
                best, face = half + ry, 8
            if face == 0:
                break
            sign = 1.0 if face == 1 or face == 4 else -1.0
            axis = 0 if face <= 2 else 1
            data[axis, i] += 2.0 * sign * best
            if velocities and sign * (data[2 + axis, i] - wvel[axis, w]) < 0.0:
                data[2 + axis, i] = wvel[axis, w]
            returned[i] = 1
            break


def return_from_walls(data: np.ndarray, neighbors, walls, exposed: np.ndarray,
                      velocities: bool = True, returned: np.ndarray | None = None) -> int:
    """Put fluid particles found inside a wall cell back (data: rows x, y, u, v, ... (at
    least 4, N), in place; ``velocities`` False leaves rows 2-3 alone); returns how many were
    moved (0 without walls). ``returned``: an (N,) int8 work array (allocated if None)."""
    terms = neighbors.wall_terms
    if terms is None:
        return 0
    wx, wy, wvol, wptr, widx = terms
    if returned is None:
        returned = np.empty(data.shape[1], np.int8)
    _return_particles(data, neighbors.period, wx, wy, wvol, walls.vel, exposed, wptr, widx,
                      velocities, returned)
    return int(returned.sum())
