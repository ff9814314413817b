"""First-order Taylor correction of the fields after a shift (docs/equations.md §4.5).

    phi_i <- phi_i + dr_i . <grad phi>_i^L,   <grad phi>_i^L = L_i sum_j (phi_j - phi_i) grad_i W_ij V_j

for phi = u, v, rho, with the renormalised gradient (Randles & Libersky 1996) evaluated at
the positions before the shift; free-surface particles are left as they are. Off by
default for every shifter (delta-plus-SPH, Sun et al. 2017, does not interpolate).
"""

import numpy as np
from numba import njit, prange

from shiftbench import kernels
from shiftbench.api import Parameter

#: the parameter every shifter that offers the correction declares under this name
TAYLOR_CORRECTION = Parameter(False, "-", "first-order Taylor correction of u, v, rho after the shift")


@njit(cache=True, inline="always")
def _apply(lmat, i, gx, gy, dr):
    """dr_i . (L_i g)."""
    return dr[0, i] * (lmat[0, i] * gx + lmat[1, i] * gy) + dr[1, i] * (lmat[1, i] * gx + lmat[2, i] * gy)


@njit(cache=True, parallel=True)
def _correct(data, vol, ptr, idx, period, h, lmat, dr, skip, out):
    """out[2:5] = corrected u, v, rho (out[0:2] untouched)."""
    x, y, u, v, rho = data[0], data[1], data[2], data[3], data[4]
    box = kernels.period_terms(period)
    for i in prange(x.shape[0]):
        out[2, i], out[3, i], out[4, i] = u[i], v[i], rho[i]
        if skip[i] or (dr[0, i] == 0.0 and dr[1, i] == 0.0):
            continue
        gux = guy = gvx = gvy = grx = gry = 0.0
        for k in range(ptr[i], ptr[i + 1]):
            j = idx[k]
            rx, ry, r = kernels.pair(x[i], y[i], x[j], y[j], box)
            f = vol[j] * kernels.dw_over_r(r, h)
            du, dv, drho = u[j] - u[i], v[j] - v[i], rho[j] - rho[i]
            gux += du * f * rx
            guy += du * f * ry
            gvx += dv * f * rx
            gvy += dv * f * ry
            grx += drho * f * rx
            gry += drho * f * ry
        out[2, i] = u[i] + _apply(lmat, i, gux, guy, dr)
        out[3, i] = v[i] + _apply(lmat, i, gvx, gvy, dr)
        out[4, i] = rho[i] + _apply(lmat, i, grx, gry, dr)


def taylor_correct(state, ctx, dr) -> None:
    """Correct u, v, rho of ``state`` in place for the displacement dr (2, N) about to be applied."""
    surface = ctx.surface()
    out = np.empty_like(state.data)
    _correct(state.data, state.volume, ctx.neighbors.ptr, ctx.neighbors.idx,
             ctx.neighbors.period, ctx.h,
             surface.lmat, dr, surface.free_surface, out)
    state.data[2:5] = out[2:5]
