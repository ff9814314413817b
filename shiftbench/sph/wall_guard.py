"""Shifting next to solid walls: no shift towards a wall a particle is already close to
(docs/equations.md §9.5).

A shift is a numerical regularisation, not physics: it may slide a particle along a wall but
must not push it into one. For every fluid particle whose nearest wall particle is closer than
h/2 (where |W'| of the Wendland C2 kernel is largest: closer in, a wall particle's share of
grad C weakens as the particle approaches, so concentration shifting stops pushing it out),
the component of the displacement along the wall's inward direction is removed. (A threshold
of dx, the rest distance of the first fluid row, made the guard a ratchet: at rest every
jitter away from the wall passed and every one towards it was cut, and the still pool's
fluid crept off the floor.) The wall's
direction at particle i is that of grad_i of the walls' share of the concentration,
sum_w V_w grad_i W_iw, which points from i towards the walls (also at corners).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from shiftbench import kernels


@njit(cache=True, parallel=True)
def _limit(x, y, period, wx, wy, wvol, wptr, widx, h, near2, dr, changed):
    box = kernels.period_terms(period)
    for i in prange(x.shape[0]):
        changed[i] = False
        if wptr[i] == wptr[i + 1]:
            continue
        gx = 0.0
        gy = 0.0
        closest2 = 1e300
        for k in range(wptr[i], wptr[i + 1]):
            w = widx[k]
            rx, ry, r = kernels.pair(x[i], y[i], wx[w], wy[w], box)
            r2 = rx * rx + ry * ry
            closest2 = min(closest2, r2)
            f = wvol[w] * kernels.dw_over_r(r, h)
            gx += f * rx
            gy += f * ry
        g = math.sqrt(gx * gx + gy * gy)
        if closest2 >= near2 or g == 0.0:
            continue
        nx = gx / g  # towards the walls
        ny = gy / g
        towards = dr[0, i] * nx + dr[1, i] * ny
        if towards > 0.0:
            dr[0, i] -= towards * nx
            dr[1, i] -= towards * ny
            changed[i] = True


def limit_wall_approach(state, neighbors, dr: np.ndarray, h: float) -> int:
    """Remove, in place, the wall-ward part of dr (2, N) [m] for particles within h/2 of a
    wall particle; returns how many were changed (0 without walls)."""
    terms = neighbors.wall_terms
    if terms is None:
        return 0
    wx, wy, wvol, wptr, widx = terms
    changed = np.empty(state.n, np.bool_)
    _limit(state.data[0], state.data[1], neighbors.period, wx, wy, wvol, wptr, widx, h,
           0.25 * h * h, dr, changed)
    return int(changed.sum())
