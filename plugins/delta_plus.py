"""Explicit shifting of the delta-plus-SPH model (Sun, Colagrossi, Marrone, Zhang,
CMAME 315 (2017) 25, Eq. 7; physics.md section 3):

    dr_i = -CFL Ma (2h)^2 sum_j [1 + R (W_ij / W(dx))^n] grad_i W_ij m_j / (rho_i + rho_j)

with CFL Ma = dt U / h, R = 0.2, n = 4. Free surface (physics.md 3.2): no shift for
lambda < 0.4, the tangential part (I - n n^T) dr for 0.4 <= lambda <= 0.75, the full
shift inside; n = -L grad C / |L grad C| from the core. The 0.4 / 0.75 thresholds come
from implementations, not checked against Sun 2017 [physics.md: U].
"""
import math

import numpy as np
from numba import njit, prange

from shiftbench import Parameter, Shifter, ShiftResult, hookimpl, kernels
from shiftbench.sph.field_correction import TAYLOR_CORRECTION


@njit(cache=True, parallel=True)
def delta_plus_displacement(data, mass, ptr, idx, h, w_dx, R, n_exp, coeff, lam,
                            normal, lam_zero, lam_free, cap, wall, out, mode):
    """Write dr (2, N) into out; mode[i] = 0 full, 1 projected, 2 zeroed (surface or wall)."""
    x, y, rho = data[0], data[1], data[4]
    for i in prange(x.shape[0]):
        if lam[i] < lam_zero or wall[i]:
            out[0, i] = 0.0
            out[1, i] = 0.0
            mode[i] = 2
            continue
        sx = 0.0
        sy = 0.0
        for k in range(ptr[i], ptr[i + 1]):
            j = idx[k]
            rx = x[i] - x[j]
            ry = y[i] - y[j]
            r = math.sqrt(rx * rx + ry * ry)
            f = (1.0 + R * (kernels.w(r, h) / w_dx) ** n_exp) * kernels.dw_over_r(r, h) \
                * mass[j] / (rho[i] + rho[j])
            sx += f * rx
            sy += f * ry
        dx_ = -coeff * sx
        dy_ = -coeff * sy
        mode[i] = 0
        if lam[i] <= lam_free:  # keep the tangential component only
            nx, ny = normal[0, i], normal[1, i]
            dn = dx_ * nx + dy_ * ny
            dx_ -= dn * nx
            dy_ -= dn * ny
            mode[i] = 1
        if cap > 0.0:
            mag = math.sqrt(dx_ * dx_ + dy_ * dy_)
            if mag > cap:
                dx_ *= cap / mag
                dy_ *= cap / mag
        out[0, i] = dx_
        out[1, i] = dy_


class DeltaPlus(Shifter):
    """Explicit delta-plus-SPH particle shifting (Sun et al. 2017)."""

    name = "delta_plus"
    description = "explicit shifting of delta-plus-SPH (Sun et al. 2017), Table II 'Explicit'"
    parameters = {
        "R": Parameter(0.2, "-", "anti-clustering coefficient", low=0.0),
        "n": Parameter(4, "-", "anti-clustering exponent", low=1),
        "velocity": Parameter("reference", "-",
                              "U in Ma = U/c0: the case's reference velocity or the current max speed",
                              choices=("reference", "max")),
        "lambda_zero": Parameter(0.4, "-", "no shift below this lambda (free surface)", low=0.0),
        "lambda_free": Parameter(0.75, "-", "tangential shift only up to this lambda", low=0.0),
        "max_shift": Parameter(0.0, "dx", "cap on |dr| per step, 0 = no cap", low=0.0),
        "taylor_correction": TAYLOR_CORRECTION,
    }

    def setup(self, case, solver) -> None:
        self.w_dx = kernels.w(case.dx, case.h)

    def shift(self, state, ctx) -> ShiftResult:
        surface = ctx.surface("lambda")  # lambda and normals only; the scan is not used here
        u = ctx.u_ref if self.velocity == "reference" else float(np.hypot(*state.vel).max())
        coeff = ctx.dt * u / ctx.h * (2.0 * ctx.h) ** 2  # CFL Ma (2h)^2 [m^2]
        n = state.n
        dr = np.empty((2, n))
        mode = np.empty(n, np.int8)
        delta_plus_displacement(state.data, state.mass, ctx.neighbors.ptr, ctx.neighbors.idx,
                                ctx.h, self.w_dx, self.R, self.n, coeff, surface.lam,
                                surface.normal, self.lambda_zero, self.lambda_free,
                                self.max_shift * ctx.dx, ctx.wall, dr, mode)
        return ShiftResult(
            displacement=dr, flagged=mode != 2, correct_fields=self.taylor_correction,
            extra={"zeroed_fraction": float(np.count_nonzero(mode == 2)) / n,
                   "projected_fraction": float(np.count_nonzero(mode == 1)) / n})


@hookimpl
def shiftbench_register_shifters():
    return [DeltaPlus]
