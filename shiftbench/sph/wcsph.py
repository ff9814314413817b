"""The delta-SPH weakly-compressible solver (docs/equations.md §4).

Continuity with the density diffusion of Antuono et al., CPC 183 (2012) 2570
(renormalised gradients), momentum with the delta-SPH artificial viscosity
alpha h c0 (Antuono et al. 2010), linear or Tait equation of state, classical
RK4 with dt = CFL h / c0. Hot loops are numba; a step allocates nothing
proportional to N (tests/test_solver.py checks it).
"""
import math
from collections import namedtuple
from dataclasses import dataclass
from time import perf_counter

import numpy as np
from numba import njit, prange, types
from numba.extending import overload

from shiftbench import hookimpl, kernels
from shiftbench.api import Parameter, ParameterError, Solver
from shiftbench.neighbors import NeighborList
from shiftbench.sph.kernel_sums import FAST, renormalisation_inverse, wall_sums
from shiftbench.sph.wall_guard import limit_wall_approach
from shiftbench.sph.wall_return import exposed_faces, return_from_walls


@njit(cache=True, inline="always")
def pressure(rho, rho0, c0, tait, p_min):
    """p [Pa]: linear c0^2 (rho - rho0), or Tait with gamma = 7; at least p_min (0 with
    negative_pressure = clip, -inf otherwise; docs/equations.md §4.2)."""
    if tait:
        p = rho0 * c0 * c0 / 7.0 * ((rho / rho0) ** 7 - 1.0)
    else:
        p = c0 * c0 * (rho - rho0)
    return max(p, p_min)


@njit(cache=True, inline="always")
def artificial_viscosity(uji, vji, rx, ry, inv_r2, visc, approaching_only):
    """q = visc pi_ij [Pa], the alpha h c0 term of one pair (Antuono et al. 2010; docs/equations.md
    §4.1): its force on i, before the division by rho_i, is q f (rx, ry).

    uji, vji: u_j - u_i [m/s]; (rx, ry) = r_i - r_j [m]; inv_r2 = 1 / |r_ij|^2 [1/m^2];
    visc = alpha h c0 rho0 [kg/(m s)]; pi_ij = -(u_ji . r_ij) / r^2; Monaghan's form
    (``approaching_only``) keeps approaching pairs only."""
    pij = -(uji * rx + vji * ry) * inv_r2
    if approaching_only and pij > 0.0:
        pij = 0.0
    return visc * pij


@njit(cache=True, inline="always")
def morris_viscosity(rho_sum, f, r2, nu, eta2):
    """m [kg/(m^3 s)], the laminar viscosity of Morris, Fox & Zhu (JCP 136, 1997;
    docs/equations.md §4.1) of one pair: its force on i, before the division by rho_i, is
    -m (u_j - u_i). rho_sum = rho_i + rho_j [kg/m^3]; f = V_j W'(r) / r [1/m^2]; r2 = |r_ij|^2
    and eta2 = 0.01 h^2 [m^2]; nu [m^2/s]."""
    return nu * rho_sum * f * r2 / (r2 + eta2)


@njit(cache=True, inline="always")
def density_of(p, rho0, c0, tait):
    """rho [kg/m^3] of pressure p: the inverse of :func:`pressure` (Tait clipped at a
    thousandth of rho0 for a strongly negative p, where it has no inverse)."""
    if tait:
        return rho0 * max(1.0 + 7.0 * p / (rho0 * c0 * c0), 1e-21) ** (1.0 / 7.0)
    return rho0 + p / (c0 * c0)


@njit(cache=True, parallel=True)
def _wall_extrapolation(data, p, period, wx, wy, fptr, fidx, gx, gy, wvel, model, wp, wrho,
                        wvvisc):
    """Adami, Hu & Adams (JCP 231, 2012) Eqs. 22, 27: for every wall particle w, from the
    fluid f within 2h,

        p_w = (sum_f p_f W_wf + (g - a_w) . sum_f rho_f (x_w - x_f) W_wf) / sum_f W_wf
        v~_w = sum_f v_f W_wf / sum_f W_wf,   viscous velocity 2 v_wall - v~_w (no-slip)

    (gx, gy: g - a_w per wall particle), rho_w by the inverse EOS. A wall particle with no
    fluid near has p_w = 0 and the wall's velocity (docs/equations.md §9). ``model``: a
    :data:`WallTerms` as a plain tuple (:meth:`Model.wall_terms`)."""
    no_slip, clip_negative, h, c0, rho0, tait = model  # WallTerms' order
    x, y, u, v, rho = data[0], data[1], data[2], data[3], data[4]
    box = kernels.period_terms(period)
    for w in prange(wx.shape[0]):
        sw = 0.0
        sp = 0.0
        srx = 0.0
        sry = 0.0
        su = 0.0
        sv = 0.0
        for k in range(fptr[w], fptr[w + 1]):
            f = fidx[k]
            rx, ry, r = kernels.pair(wx[w], wy[w], x[f], y[f], box)
            wk = kernels.w_clipped(r, h)
            sw += wk
            sp += p[f] * wk
            srx += rho[f] * rx * wk
            sry += rho[f] * ry * wk
            su += u[f] * wk
            sv += v[f] * wk
        pw = 0.0
        ut = wvel[0, w]
        vt = wvel[1, w]
        if sw > 0.0:
            pw = (sp + gx[w] * srx + gy[w] * sry) / sw
            ut = su / sw
            vt = sv / sw
        if clip_negative and pw < 0.0:
            pw = 0.0
        wp[w] = pw
        wrho[w] = density_of(pw, rho0, c0, tait)
        if no_slip:
            wvvisc[0, w] = 2.0 * wvel[0, w] - ut
            wvvisc[1, w] = 2.0 * wvel[1, w] - vt
        else:
            wvvisc[0, w] = ut
            wvvisc[1, w] = vt


@njit(cache=True, parallel=True)
def _wall_forces(data, mass, p, period, wx, wy, wvol, fptr, fidx, wp, wrho, wvvisc, model, fp, fv):
    """Force [N/m] of the fluid on each wall particle, pressure part into fp (2, Nw) and
    viscous part into fv: minus the wall terms of the fluid's momentum equation times m_f
    (docs/equations.md §9), summed over the fluid within 2h of each wall particle; p: the
    fluid pressure (N,) as the solver uses it; ``model``: a :data:`RateTerms` as a plain tuple."""
    h, c0, rho0, alpha, _, approaching_only, morris_nu, viscous = model  # RateTerms' order
    visc = alpha * h * c0 * rho0
    x, y, u, v, rho = data[0], data[1], data[2], data[3], data[4]
    box = kernels.period_terms(period)
    eta2 = 0.01 * h * h
    for w in prange(wx.shape[0]):
        fpx = fpy = fvx = fvy = 0.0
        for k in range(fptr[w], fptr[w + 1]):
            f = fidx[k]
            rx, ry, r = kernels.pair(x[f], y[f], wx[w], wy[w], box)
            r2 = rx * rx + ry * ry
            inv_r2 = 1.0 / r2
            g = wvol[w] * kernels.dw_over_r(r, h)
            scale = mass[f] / rho[f]
            s = (p[f] + wp[w]) * g * scale
            fpx += s * rx
            fpy += s * ry
            if viscous:
                uji = wvvisc[0, w] - u[f]
                vji = wvvisc[1, w] - v[f]
                if morris_nu > 0.0:
                    m = morris_viscosity(rho[f] + wrho[w], g, r2, morris_nu, eta2) * scale
                    fvx += m * uji
                    fvy += m * vji
                else:
                    q = artificial_viscosity(uji, vji, rx, ry, inv_r2, visc, approaching_only)
                    fvx -= q * g * rx * scale
                    fvy -= q * g * ry * scale
        fp[0, w] = fpx
        fp[1, w] = fpy
        fv[0, w] = fvx
        fv[1, w] = fvy


@njit(cache=True, parallel=True, fastmath=FAST, error_model="numpy")
def _pressure_and_volume(data, mass, c0, rho0, tait, p_min, p, vol):
    """p_i and V_i = m_i/rho_i, at every stage (the density-gradient pass may be skipped)."""
    rho = data[4]
    for i in prange(rho.shape[0]):
        p[i] = pressure(rho[i], rho0, c0, tait, p_min)
        vol[i] = mass[i] / rho[i]


@njit(cache=True, parallel=True, fastmath=FAST, error_model="numpy")
def _density_gradient(data, vol, ptr, idx, period, h, grho):
    """<grad rho>_i^L = L_i sum_j (rho_j - rho_i) grad_i W_ij V_j (docs/equations.md §2),
    with the volumes of :func:`_pressure_and_volume`."""
    x, y, rho = data[0], data[1], data[4]
    box = kernels.period_terms(period)
    for i in prange(x.shape[0]):
        xi, yi, rhoi = x[i], y[i], rho[i]
        gx = 0.0
        gy = 0.0
        mxx = 0.0
        mxy = 0.0
        myy = 0.0
        for k in range(ptr[i], ptr[i + 1]):
            j = idx[k]
            rx, ry, r = kernels.pair(xi, yi, x[j], y[j], box)
            f = vol[j] * kernels.dw_over_r(r, h)
            fx = f * rx
            fy = f * ry
            d = rho[j] - rhoi
            gx += d * fx
            gy += d * fy
            mxx -= fx * rx
            mxy -= fx * ry
            myy -= fy * ry
        lxx, lxy, lyy, lam = renormalisation_inverse(mxx, mxy, myy)
        grho[0, i] = lxx * gx + lxy * gy
        grho[1, i] = lxy * gx + lyy * gy


@njit(cache=True, parallel=True, fastmath=FAST, error_model="numpy")
def _transport_correction(data, vol, mass, ptr, idx, period, h, scale, du):
    """The transport-velocity correction of Adami, Hu & Adams (JCP 241, 2013),

        du_i = -scale / m_i sum_j (V_i^2 + V_j^2) grad_i W_ij   [m/s],

    scale = p_b dt_A / 2 [Pa s] with the background pressure p_b and Adami's step
    dt_A = h / (4 c0), so that du does not depend on this solver's own step
    (docs/equations.md §4.7). Zero on a perfect lattice; it pushes particles towards one."""
    x, y = data[0], data[1]
    box = kernels.period_terms(period)
    for i in prange(x.shape[0]):
        vi2 = vol[i] * vol[i]
        sx = 0.0
        sy = 0.0
        for k in range(ptr[i], ptr[i + 1]):
            j = idx[k]
            rx, ry, r = kernels.pair(x[i], y[i], x[j], y[j], box)
            g = (vi2 + vol[j] * vol[j]) * kernels.dw_over_r(r, h)
            sx += g * rx
            sy += g * ry
        du[0, i] = -scale * sx / mass[i]
        du[1, i] = -scale * sy / mass[i]


@njit(cache=True, parallel=True, fastmath=FAST, error_model="numpy")
def _neighbour_mean_pressure(data, p, ptr, idx, period, h, p_mean):
    """p_mean_i [Pa]: the mean pressure of particle i and its fluid neighbours within 2h
    (Basa, Quinlan & Lastiwka, IJNMF 60, 2009; docs/equations.md §4.6)."""
    x, y = data[0], data[1]
    box = kernels.period_terms(period)
    reach2 = (kernels.SUPPORT * h) ** 2
    for i in prange(x.shape[0]):
        total = p[i]
        count = 1.0
        for k in range(ptr[i], ptr[i + 1]):
            j = idx[k]
            rx, ry, _ = kernels.pair(x[i], y[i], x[j], y[j], box)
            if rx * rx + ry * ry < reach2:
                total += p[j]
                count += 1.0
        p_mean[i] = total / count


def _wall_rates(walls, fields, i, xi, yi, ui, vi, rhoi, pi, box, h, visc, eta2,
                morris_nu, approaching_only, viscous):
    """The wall neighbours' share of fluid particle i's velocity divergence and pressure and
    viscous forces, (div, ax, ay) before the division by rho_i (compiled code only; zeros and
    no code for walls None)."""
    if walls is None:  # the pure-Python run of a fluid-only loop (shiftbench.selfcheck)
        return 0.0, 0.0, 0.0
    raise NotImplementedError("_wall_rates with walls is used inside numba-compiled loops only")


@overload(_wall_rates, inline="always")
def _wall_rates_typed(walls, fields, i, xi, yi, ui, vi, rhoi, pi, box, h, visc, eta2,
                      morris_nu, approaching_only, viscous):
    if isinstance(walls, types.NoneType):
        return (lambda walls, fields, i, xi, yi, ui, vi, rhoi, pi, box, h, visc,
                eta2, morris_nu, approaching_only, viscous: (0.0, 0.0, 0.0))

    def impl(walls, fields, i, xi, yi, ui, vi, rhoi, pi, box, h, visc, eta2,
             morris_nu, approaching_only, viscous):
        wx, wy, wvol, wptr, widx = walls
        wp, wrho, wvel, wvvisc = fields
        div = ax = ay = 0.0
        for k in range(wptr[i], wptr[i + 1]):
            j = widx[k]
            rx, ry, r = kernels.pair(xi, yi, wx[j], wy[j], box)
            r2 = rx * rx + ry * ry
            f = wvol[j] * kernels.dw_over_r(r, h)
            div += f * ((wvel[0, j] - ui) * rx + (wvel[1, j] - vi) * ry)
            s = -(pi + wp[j]) * f
            ax += s * rx
            ay += s * ry
            if viscous:
                uji = wvvisc[0, j] - ui
                vji = wvvisc[1, j] - vi
                if morris_nu > 0.0:
                    m = morris_viscosity(rhoi + wrho[j], f, r2, morris_nu, eta2)
                    ax -= m * uji
                    ay -= m * vji
                else:
                    q = artificial_viscosity(uji, vji, rx, ry, 1.0 / r2, visc, approaching_only)
                    ax += q * f * rx
                    ay += q * f * ry
        return div, ax, ay
    return impl


@njit(cache=True, parallel=True, fastmath=FAST, error_model="numpy")
def _rates(data, vol, ptr, idx, period, walls, wall_fields, model, p, grho, du, shift_terms,
           p_mean, out):
    """Time derivatives of (x, y, u, v, rho) without the body force, into out (5, N).

    ``model``: the terms fixed at setup, a :data:`RateTerms` as a plain tuple (its order).

    ``du`` (2, N) [m/s], or None: a shifting velocity (the transport-velocity correction of
    :func:`_transport_correction`, or a shifter's that enters the velocity). Particles then
    move with u + du; ``shift_terms`` = (moves, flux, momentum) says what else knows of it
    (docs/equations.md §4.7, §4.8): ``moves``, the continuity equation follows the particle,
    -rho div(u + du); ``flux``, it gains div(rho du) (Sun et al., CMAME 348, 2019); momentum
    0: nothing, 1: div(rho u (x) du) / rho (Adami, Hu & Adams, JCP 241, 2013), 2: div(u (x)
    du) - u div du = (du . grad) u (Sun et al. 2019). Walls (du_w = 0) enter these sums
    through sum_w V_w grad W. None compiles none of it.

    ``p_mean`` (N,) [Pa], or None: the neighbours' mean pressure of
    :func:`_neighbour_mean_pressure`; the pressure force then uses p - p_mean_i for i and
    its neighbours (Basa, Quinlan & Lastiwka, IJNMF 60, 2009; docs/equations.md §4.6).

    ``morris_nu`` > 0 replaces the alpha term by the laminar viscosity of Morris, Fox & Zhu
    (JCP 136, 1997) with kinematic viscosity nu [m^2/s] (docs/equations.md §4.1).
    Wall particles (``walls``: NeighborList.wall_terms; ``wall_fields``: their extrapolated
    pressure and density, velocity and viscous velocity; both None without walls) enter the
    continuity equation with the wall's velocity, the momentum equation with p_w, and the
    viscous term only if ``wall_viscous`` (no-slip); never the density diffusion
    (docs/equations.md §9)."""
    h, c0, rho0, alpha, delta, approaching_only, morris_nu, wall_viscous = model  # RateTerms'
    morris = morris_nu > 0.0
    eta2 = 0.01 * h * h
    x, y, u, v, rho = data[0], data[1], data[2], data[3], data[4]
    box = kernels.period_terms(period)
    visc = alpha * h * c0 * rho0
    diff = delta * h * c0
    moves, flux, momentum = shift_terms
    for i in prange(x.shape[0]):
        div = 0.0
        dif = 0.0
        ax = 0.0
        ay = 0.0
        flx = 0.0  # div(rho du)
        sx = 0.0   # (du . grad) u, per unit mass
        sy = 0.0
        pi = p[i]  # (p_i - p_mean_i) + (p_j - p_mean_i) = (p_i - 2 p_mean_i) + p_j
        if p_mean is not None:
            pi -= 2.0 * p_mean[i]
        for k in range(ptr[i], ptr[i + 1]):
            j = idx[k]
            rx, ry, r = kernels.pair(x[i], y[i], x[j], y[j], box)
            r2 = rx * rx + ry * ry
            # no branches here: listed pairs beyond 2h have f = 0; coincident particles
            # (r = 0) give NaN, which the runner reports as a diverged run
            f = vol[j] * kernels.dw_over_r(r, h)  # V_j grad_i W_ij = f (rx, ry)
            inv_r2 = 1.0 / r2
            uji = u[j] - u[i]
            vji = v[j] - v[i]
            div += f * (uji * rx + vji * ry)
            if du is not None:
                di = du[0, i] * rx + du[1, i] * ry
                dj = du[0, j] * rx + du[1, j] * ry
                if moves:  # div du = sum_j V_j (du_j - du_i) . grad_i W_ij
                    div += f * (dj - di)
                if flux:  # div(rho du) = sum_j V_j (rho_i du_i + rho_j du_j) . grad_i W_ij
                    flx += f * (rho[i] * di + rho[j] * dj)
                if momentum == 1:  # A = rho u du: (1/rho_i) sum_j V_j (A_i + A_j) . grad_i W
                    ai = rho[i] * di
                    aj = rho[j] * dj
                    ax += f * (ai * u[i] + aj * u[j])
                    ay += f * (ai * v[i] + aj * v[j])
                elif momentum == 2:  # sum_j V_j (u_i du_i + u_j du_j - u_i (du_j - du_i)) . grad W
                    sx += f * (u[i] * (2.0 * di - dj) + u[j] * dj)
                    sy += f * (v[i] * (2.0 * di - dj) + v[j] * dj)
            # psi_ij = 2 (rho_j - rho_i) (x_j - x_i) / r^2 - (<grad rho>_i + <grad rho>_j)
            drho_ji = 2.0 * (rho[j] - rho[i]) * inv_r2
            psix = -drho_ji * rx - (grho[0, i] + grho[0, j])
            psiy = -drho_ji * ry - (grho[1, i] + grho[1, j])
            dif += f * (psix * rx + psiy * ry)
            if morris:
                s = -(pi + p[j]) * f
                m = morris_viscosity(rho[i] + rho[j], f, r2, morris_nu, eta2)
                ax += s * rx - m * uji
                ay += s * ry - m * vji
            else:
                q = artificial_viscosity(uji, vji, rx, ry, inv_r2, visc, approaching_only)
                s = (q - (pi + p[j])) * f
                ax += s * rx
                ay += s * ry
        wdiv, wax, way = _wall_rates(walls, wall_fields, i, x[i], y[i], u[i], v[i], rho[i], pi,
                                     box, h, visc, eta2, morris_nu, approaching_only,
                                     wall_viscous)
        div += wdiv
        ax += wax
        ay += way
        out[0, i] = u[i]
        out[1, i] = v[i]
        if du is not None:
            out[0, i] += du[0, i]
            out[1, i] += du[1, i]
            # the walls' share (du_w = 0): each term is du_i . sum_w V_w grad_i W_iw
            _, gwx, gwy, _, _, _ = wall_sums(walls, x[i], y[i], box, h, i)
            dw = du[0, i] * gwx + du[1, i] * gwy
            if moves:
                div -= dw
            if flux:
                flx += rho[i] * dw
            if momentum == 1:
                sx += u[i] * dw
                sy += v[i] * dw
            elif momentum == 2:
                sx += 2.0 * u[i] * dw
                sy += 2.0 * v[i] * dw
            out[2, i] = ax / rho[i] + sx
            out[3, i] = ay / rho[i] + sy
            out[4, i] = -rho[i] * div + diff * dif + flx
        else:
            out[2, i] = ax / rho[i]
            out[3, i] = ay / rho[i]
            out[4, i] = -rho[i] * div + diff * dif


@njit(cache=True, parallel=True)
def _rk4_stage(y0, k, acc, ys, wa, wy, first):
    """acc = (0 if first else acc) + wa k and ys = y0 + wy k, for (5, N) arrays, one pass."""
    for r in range(y0.shape[0]):
        for i in prange(y0.shape[1]):
            kv = k[r, i]
            acc[r, i] = wa * kv if first else acc[r, i] + wa * kv
            ys[r, i] = y0[r, i] + wy * kv


@njit(cache=True, parallel=True)
def _rk4_final(y0, k, acc, wa, out):
    """out = y0 + acc + wa k (the RK4 result)."""
    for r in range(y0.shape[0]):
        for i in prange(y0.shape[1]):
            out[r, i] = y0[r, i] + acc[r, i] + wa * k[r, i]


class EquationOfState:
    """Barotropic EOS p(rho) with its inverse and the specific internal energy
    e(rho) satisfying de/drho = p/rho^2 (docs/equations.md §4.2). Vectorised numpy.
    With ``clip`` the pressure is never negative, and e(rho) = e(max(rho, rho0)) stays
    consistent with it (no work is stored by expansion)."""

    def __init__(self, kind: str, c0: float, rho0: float, clip: bool = False) -> None:
        self.kind, self.c0, self.rho0, self.clip = kind, c0, rho0, clip

    @property
    def p_min(self) -> float:
        """The pressure floor [Pa] the compiled loops apply: 0 (clip) or -inf."""
        return 0.0 if self.clip else -math.inf

    def pressure(self, rho):
        if self.kind == "tait":
            p = self.rho0 * self.c0 ** 2 / 7.0 * ((rho / self.rho0) ** 7 - 1.0)
        else:
            p = self.c0 ** 2 * (rho - self.rho0)
        return np.maximum(p, 0.0) if self.clip else p

    def density(self, p):
        if self.kind == "tait":
            return self.rho0 * (1.0 + 7.0 * p / (self.rho0 * self.c0 ** 2)) ** (1.0 / 7.0)
        return self.rho0 + p / self.c0 ** 2

    def energy(self, rho):
        """e(rho) [J/kg], zero at rho0."""
        r = rho / self.rho0
        if self.clip:
            r = np.maximum(r, 1.0)
        if self.kind == "tait":
            return self.c0 ** 2 / 7.0 * ((r ** 6 - 1.0) / 6.0 + 1.0 / r - 1.0)
        return self.c0 ** 2 * (np.log(r) + 1.0 / r - 1.0)


#: the fixed terms of the rate and wall-force passes, as :func:`_rates` and :func:`_wall_forces`
#: read them by name (h [m], c0 [m/s], rho0 [kg/m^3], alpha, delta, approaching_only: the
#: Monaghan form keeps approaching pairs only, morris_nu [m^2/s]: > 0 selects the Morris term,
#: wall_viscous: the viscous term sees the walls (no-slip))
RateTerms = namedtuple("RateTerms", "h c0 rho0 alpha delta approaching_only morris_nu "
                                    "wall_viscous")
#: the fixed terms of :func:`_wall_extrapolation` (no_slip, clip_negative, h, c0, rho0, tait)
WallTerms = namedtuple("WallTerms", "no_slip clip_negative h c0 rho0 tait")


@dataclass(frozen=True)
class Model:
    """The physics a run settled on: the solver's parameters and the case's choices resolved
    once, at check and at setup (docs/equations.md §4). The compiled passes get their fixed
    terms from it as tuples; the summary records it (:meth:`record`)."""

    h: float                 #: smoothing length [m]
    c0: float                #: speed of sound [m/s]
    rho0: float              #: reference density [kg/m^3]
    eos: EquationOfState
    viscous_term: str        #: delta_sph, monaghan or morris (§4.1)
    nu: float                #: the kinematic viscosity modelled [m^2/s]
    alpha: float             #: alpha of the alpha h c0 term (0 with morris)
    delta: float             #: density-diffusion coefficient
    pressure_force: str      #: sum or local_mean (§4.6)
    wall_slip: str           #: no_slip or free_slip (walled cases, §9)
    wall_pressure: str       #: adami or non_negative
    transport: str           #: none or adami (§4.7)
    background_pressure: float  #: p_b of transport = adami [Pa]

    def rate_terms(self) -> RateTerms:
        """The fixed terms of :func:`_rates` and :func:`_wall_forces` (:data:`RateTerms`)."""
        morris_nu = self.nu if self.viscous_term == "morris" else 0.0
        return RateTerms(float(self.h), float(self.c0), float(self.rho0), float(self.alpha),
                         float(self.delta), self.viscous_term == "monaghan", float(morris_nu),
                         self.wall_slip == "no_slip")

    def wall_terms(self) -> WallTerms:
        """The fixed terms of :func:`_wall_extrapolation` (:data:`WallTerms`)."""
        return WallTerms(self.wall_slip == "no_slip", self.wall_pressure == "non_negative",
                         float(self.h), float(self.c0), float(self.rho0), self.eos.kind == "tait")

    def record(self, walls: bool) -> dict:
        """The summary's columns of what ran (the wall ones for a walled case only)."""
        out = {"viscosity_model": self.viscous_term, "nu": self.nu,
               "alpha_effective": self.alpha,
               "negative_pressure": "clip" if self.eos.clip else "keep",
               "pressure_force": self.pressure_force, "transport": self.transport}
        if self.transport != "none":
            out["background_pressure_Pa"] = self.background_pressure
        if walls:
            out["wall_slip"] = self.wall_slip
            out["wall_pressure"] = self.wall_pressure
        return out


class WCSPH(Solver):
    """delta-SPH: continuity + density diffusion, momentum + artificial viscosity, RK4 (docs/equations.md §4)."""

    name = "wcsph"
    description = "delta-SPH WCSPH (Antuono 2010/2012): density diffusion, alpha h c0 viscosity, RK4"
    parameters = {
        "cfl": Parameter(1.0, "-", "Courant number, dt = cfl h / c0 (RK4 stable to about 2.5)",
                         low=0.0, low_open=True, high=2.5),
        "integrator": Parameter("rk4", "-", "time integrator: classical fourth-order Runge-Kutta "
                                "(rk4, Antuono et al. 2010), or the explicit midpoint rule, a "
                                "second-order predictor-corrector (midpoint: two right-hand "
                                "sides a step; give it a smaller cfl); docs/equations.md §4.3", choices=("rk4", "midpoint")),
        "alpha": Parameter(0.015, "-", "artificial viscosity coefficient of the alpha h c0 term, "
                           "where the case sets no viscosity of its own", low=0.0),
        "delta": Parameter(0.1, "-", "density-diffusion coefficient (Antuono 2012)", low=0.0),
        "eos": Parameter("linear", "-", "equation of state", choices=("linear", "tait")),
        "viscosity": Parameter("case", "-",
                               "viscous term: the case's choice (case), alpha h c0 on all pairs "
                               "(delta_sph), on approaching pairs only (monaghan), or Morris et "
                               "al. 1997 with the case's nu (morris); docs/equations.md §4.1",
                               choices=("case", "delta_sph", "monaghan", "morris")),
        # above ~10 dx the list is the cost: (2h + skin)^2 / (2h)^2 = 19x the pairs at h = 1.5 dx,
        # and a skin larger than the domain lists every pair (N^2 memory)
        "skin": Parameter(0.5, "dx", "Verlet skin of the neighbour list", low=0.0, high=10.0),
        "shift_every": Parameter(1, "steps", "a position shift after every n-th step only (1: "
                                 "after every step, as the shifting papers write it; the law's "
                                 "displacement is not scaled by n); docs/equations.md §4.3",
                                 low=1, high=1000),
        "density_gradient": Parameter("every_stage", "-", "<grad rho> of the density diffusion: "
                                      "computed at every RK4 stage (every_stage, Antuono 2012), "
                                      "or at a step's first stage and reused by the other three "
                                      "(first_stage: one pair pass fewer per later stage); "
                                      "docs/equations.md §4.3", choices=("every_stage", "first_stage")),
        # Morris et al. (1997) give 0.125; with the alpha form at alpha = 1.07 (Taylor-Green,
        # L/dx = 200) 0.125 diverged at t = 0.14 s and 0.0625 ran (measured, RK4)
        "viscous_cfl": Parameter(0.0625, "-", "viscous time-step limit dt <= viscous_cfl h^2 / nu",
                                 low=0.0, low_open=True),
        "wall_pressure": Parameter("adami", "-", "wall pressure: Adami's extrapolation as it is, "
                                   "or with negative values set to 0 (non_negative)",
                                   choices=("adami", "non_negative")),
        "wall_slip": Parameter("case", "-", "viscous wall condition: the case's choice, no-slip "
                               "(the viscous term sees 2 v_wall - v~) or free-slip (none)",
                               choices=("case", "no_slip", "free_slip")),
        "negative_pressure": Parameter("case", "-", "negative pressures: the case's choice, kept "
                                       "(keep) or set to 0 in the momentum equation and the "
                                       "wall terms (clip); docs/equations.md §4.2",
                                       choices=("case", "keep", "clip")),
        "wall_shift": Parameter("no_approach", "-", "shifts next to walls: no shift towards a "
                                "wall for particles within h/2 of one (no_approach), or the "
                                "shifter's displacement as it is (free); docs/equations.md §9.5",
                                choices=("no_approach", "free")),
        "wall_return": Parameter("mirror", "-", "fluid found inside a wall cell after a step "
                                 "or a shift: mirrored back through the nearest wall face, its "
                                 "velocity into the wall removed (mirror), or left there "
                                 "(none, the boundary condition alone); docs/equations.md §9.6",
                                 choices=("mirror", "none")),
        "transport": Parameter("none", "-", "particle advection: with the fluid velocity "
                               "(none, delta-SPH as published), or with the transport velocity "
                               "of Adami et al. 2013 (adami: a background-pressure push and its "
                               "div(rho u du) term; fully periodic cases only); "
                               "docs/equations.md §4.7", choices=("none", "adami")),
        "pressure_force": Parameter("case", "-", "pressure force: the case's choice (case), "
                                    "(p_i + p_j) grad W (sum, delta-SPH as published), or with "
                                    "the neighbours' mean pressure taken off, (p_i + p_j - 2 "
                                    "p_mean_i) grad W (local_mean, Basa et al. 2009); "
                                    "docs/equations.md §4.6",
                                    choices=("case", "sum", "local_mean")),
        "background_pressure": Parameter(1.0, "rho0 c0^2", "background pressure p_b of "
                                         "transport = adami (Adami et al. 2013: p_b = rho0 c0^2)",
                                         low=0.0, low_open=True),
        "shift_continuity": Parameter("consistent", "-", "with a shifter that enters the "
                                      "velocity: the continuity equation follows the shifted "
                                      "particle and gains div(rho du) (consistent, Sun et al. "
                                      "2019), follows it only, -rho div(u + du) (transport), or "
                                      "ignores du, -rho div u (lagrangian); docs/equations.md "
                                      "§4.8", choices=("consistent", "transport", "lagrangian")),
        "shift_momentum": Parameter("sun2019", "-", "with a shifter that enters the velocity: "
                                    "the momentum equation gains (du . grad) u written as "
                                    "div(u (x) du) - u div du (sun2019, Sun et al. 2019), only "
                                    "its conservative part div(rho u (x) du) / rho (adami, the "
                                    "form of Adami et al. 2013: momentum kept), or nothing "
                                    "(none); docs/equations.md §4.8",
                                    choices=("sun2019", "adami", "none")),
    }

    #: a shifter that enters the velocity gives du through set_shifting_velocity()
    takes_shifting_velocity = True

    def check(self, case) -> None:
        if case.nu and "alpha" in self.given:
            raise ParameterError(
                f"wcsph.alpha has no effect on {case.name}: the case sets the kinematic viscosity "
                f"nu = {case.nu:g} m^2/s, which gives alpha = 8 nu / (h c0) = "
                f"{8.0 * case.nu / (case.h * case.c0):.4g}; change the case's own viscosity "
                "parameter instead (shiftbench list cases -v)")
        if case.alpha is not None and "alpha" in self.given:
            raise ParameterError(
                f"wcsph.alpha has no effect on {case.name}: the case sets its own artificial "
                f"viscosity alpha = {case.alpha:g}; change it with --param case.alpha=VALUE")
        if "background_pressure" in self.given and self.transport != "adami":
            raise ParameterError(
                f"wcsph.background_pressure has no effect with transport={self.transport}: it is "
                "the background pressure of transport=adami (add --param solver.transport=adami, "
                "or drop it)")
        self.settle(case)
        box = case.periodic_box()
        if self.transport != "none" and not (box and box[2] > 0 and box[3] > 0):
            raise ParameterError(f"wcsph.transport={self.transport} needs a case periodic in x and "
                                 f"y (no walls, no free surface, e.g. taylor_green); {case.name} "
                                 "is not (use transport=none)")
        try:
            self._neighbor_list(case)
        except ValueError as exc:
            raise ParameterError(f"{case.name}: {exc}") from None

    def _neighbor_list(self, case) -> NeighborList:
        return NeighborList(kernels.SUPPORT * case.h, self.skin * case.dx, case.periodic_box())

    def settle(self, case) -> Model:
        """The physics this solver runs ``case`` with (the parameters set to "case" take the
        case's declarations); a one-line ParameterError for a choice that cannot run.

        Viscosity: a case with a physical viscosity nu sets it, alpha = 8 nu / (h c0) for the
        alpha forms (their 2D equivalent, Monaghan 2005) or the Morris term with nu itself; a
        case that declares its own artificial ``alpha`` sets that; otherwise alpha is this
        solver's parameter. nu = alpha h c0 / 8 is then its equivalent (for the time step)."""
        def choice(parameter, declaration, allowed):
            # the parameter's own choices are checked by Parameter; "case" takes the case's
            if getattr(self, parameter) != "case":
                return getattr(self, parameter)
            value = getattr(case, declaration)
            if value not in allowed:
                raise ParameterError(f"{case.name}.{declaration} must be "
                                     f"{' or '.join(allowed)}; got {value!r}")
            return value
        term = choice("viscosity", "viscous_term", ("delta_sph", "monaghan", "morris"))
        clip = choice("negative_pressure", "negative_pressure", ("keep", "clip")) == "clip"
        if case.nu:
            nu, alpha = case.nu, 0.0 if term == "morris" else 8.0 * case.nu / (case.h * case.c0)
        elif term == "morris":
            raise ParameterError(f"wcsph.viscosity=morris needs a case with a kinematic viscosity "
                                 f"nu; {case.name} has none (use delta_sph or monaghan)")
        else:
            alpha = self.alpha if case.alpha is None else case.alpha
            nu = alpha * case.h * case.c0 / 8.0
        return Model(h=case.h, c0=case.c0, rho0=case.rho0,
                     eos=EquationOfState(self.eos, case.c0, case.rho0, clip),
                     viscous_term=term, nu=nu, alpha=alpha, delta=self.delta,
                     pressure_force=choice("pressure_force", "pressure_force",
                                           ("sum", "local_mean")),
                     wall_slip=choice("wall_slip", "wall_slip", ("no_slip", "free_slip")),
                     wall_pressure=self.wall_pressure, transport=self.transport,
                     background_pressure=self.background_pressure * case.rho0 * case.c0 ** 2)

    def equation_of_state(self, case) -> EquationOfState:
        return self.settle(case).eos

    def describe(self) -> dict:
        model, walls = getattr(self, "model", None), getattr(self, "walls", None)
        out = {"transport": self.transport} if model is None else model.record(walls is not None)
        out["integrator"] = self.integrator
        if getattr(self, "_shift_source", None) is not None:  # what knew of the shift
            out["shift_continuity"] = self.shift_continuity
            out["shift_momentum"] = self.shift_momentum
        if walls is not None:
            out["wall_shift"] = self.wall_shift
            out["wall_return"] = self.wall_return
        return out

    def setup(self, case, state) -> None:
        self.h, self.c0, self.rho0, self.dx = case.h, case.c0, case.rho0, case.dx
        self.case = case
        n = state.n
        #: the physics of this run, settled once (Model)
        self.model = model = self.settle(case)
        self._eos = model.eos
        self.nlist = self._neighbor_list(case)
        self._y0 = np.empty_like(state.data)
        self._ys = np.empty_like(state.data)
        self._acc = np.empty_like(state.data)
        self._k = np.empty_like(state.data)
        self._p = np.empty(n)
        self._vol = np.empty(n)
        #: wall seconds per phase, summed over the run (phase_timings() reports them)
        self._step_s = 0.0
        self.timings = {"neighbor_search": 0.0, "density_gradient_pass": 0.0, "rate_pass": 0.0}
        self._grho = np.empty((2, n))
        self._du = np.zeros((2, n)) if model.transport == "adami" else None
        self._shift_terms = (True, False, 1) if self._du is not None else (False, False, 0)
        self._shift_source = None  # a shifter's du at every right-hand side
        self._p_mean = np.empty(n) if model.pressure_force == "local_mean" else None
        self._auxiliary = self._du is not None or self._p_mean is not None
        if self._auxiliary:  # the transport correction and the mean pressure, when used
            self.timings["auxiliary_pass"] = 0.0
        self._reuse_gradient = False  # True in stages 2-4 with density_gradient = first_stage
        self.t = 0.0
        self.walls = state.walls
        # plain tuples for the compiled passes: numba's dispatch of a named tuple costs 2.0
        # instead of 0.5 us and 177 B per call (measured), which the step's allocation test sees
        self._rate_terms = tuple(model.rate_terms())
        self._wall_terms = tuple(model.wall_terms())
        self._tait = model.eos.kind == "tait"
        from shiftbench.api import Case
        self._moving = type(case).wall_motion is not Case.wall_motion
        self._returned = 0  # particles put back out of a wall since the last diagnostics()
        if self.walls is not None:
            w = self.walls
            self._exposed = exposed_faces(w)
            self._moved = np.zeros((4, n))          # positions after a shift, for wall_return
            self._returned_flags = np.empty(n, np.int8)
            self._g_wall = np.zeros((2, w.n))  # g - a_w at the wall particles
            self._wall_fields(0.0)
            w.rho[:] = case.rho0
            self.timings["wall_extrapolation"] = 0.0
            self.rates(state.data.copy(), state.mass, self._k, 0.0)  # the walls' fields at t = 0
            self.timings = dict.fromkeys(self.timings, 0.0)

    def set_shifting_velocity(self, source) -> None:
        """A shifter's du from ``source(data, t)`` at every right-hand side (api.Solver),
        with the terms shift_continuity and shift_momentum choose (docs/equations.md §4.8)."""
        if self._du is not None:
            raise ParameterError("wcsph.transport=adami and a shifter that enters the velocity "
                                 "both set the transport velocity; use transport=none")
        self._shift_source = source
        self._shift_terms = (self.shift_continuity != "lagrangian",
                             self.shift_continuity == "consistent",
                             {"none": 0, "adami": 1, "sun2019": 2}[self.shift_momentum])

    def time_step(self) -> float:
        """dt = min(cfl h / c0, viscous_cfl h^2 / nu) [s], nu the modelled viscosity (the
        second binds only for strongly viscous runs, e.g. Taylor-Green at L/dx = 200)."""
        return self._time_step(self.h, self.c0, self.model.nu)

    def planned_time_step(self, case) -> float:
        return self._time_step(case.h, case.c0, self.settle(case).nu)

    def _time_step(self, h: float, c0: float, nu: float) -> float:
        dt = self.cfl * h / c0
        return min(dt, self.viscous_cfl * h ** 2 / nu) if nu > 0 else dt

    def rhs_evaluations(self) -> int:
        return 4 if self.integrator == "rk4" else 2

    def shift_interval(self) -> int:
        return self.shift_every

    def phase_timings(self) -> dict[str, float]:
        """The pair passes' wall seconds (neighbour search, density gradient, rates, the
        wall extrapolation and auxiliary passes where they run) and the rest of the steps
        (rk4_update: the stage updates and the wall return)."""
        return {**self.timings, "rk4_update": self._step_s - sum(self.timings.values())}

    def neighbor_stats(self) -> dict[str, int]:
        nl = self.nlist
        return {"pairs_listed": nl.n_pairs, "builds": nl.builds} if nl.ptr is not None else {}

    def neighbors(self, state):
        return self.nlist.update(state.pos, state.walls)

    def limit_shift(self, state, neighbors, displacement) -> int:
        """wall_shift = no_approach: no shift towards a wall within h/2 of it (wall_guard);
        wall_return = mirror: no shift that ends inside a wall cell (wall_return)."""
        changed = 0
        if self.wall_shift != "free":
            changed = limit_wall_approach(state, neighbors, displacement, self.h)
        if self.wall_return == "mirror" and state.walls is not None:
            moved = self._moved
            np.add(state.pos, displacement, out=moved[0:2])
            returned = return_from_walls(moved, neighbors, state.walls, self._exposed,
                                         velocities=False, returned=self._returned_flags)
            if returned:
                displacement[...] = moved[0:2] - state.pos
                changed += returned
        return changed

    def diagnostics(self) -> dict:
        """wall_returned: fluid particles put back out of a wall by the solver's steps since
        the last call (wall_return = mirror; walled cases only)."""
        if self.walls is None:
            return {}
        out, self._returned = {"wall_returned": float(self._returned)}, 0
        return out

    def body_forces(self, state) -> dict:
        """Force [N/m] of the fluid on each wall body at the current state, as
        {body: (F_x, F_y, F_x pressure part, F_y pressure part)}; {} without walls."""
        w = state.walls
        if w is None:
            return {}
        nl = self.nlist.update(state.pos, w)
        p = self._p
        p[:] = self._eos.pressure(state.data[4])  # no pair pass
        _wall_extrapolation(state.data, p, nl.period, w.pos[0], w.pos[1], nl.fluid_ptr,
                            nl.fluid_idx, self._g_wall[0], self._g_wall[1], w.vel,
                            self._wall_terms, w.p, w.rho, w.vvisc)
        fp, fv = np.empty((2, w.n)), np.empty((2, w.n))
        _wall_forces(state.data, state.mass, p, nl.period, w.pos[0], w.pos[1], w.vol,
                     nl.fluid_ptr, nl.fluid_idx, w.p, w.rho, w.vvisc, self._rate_terms, fp, fv)
        nb = len(w.bodies)
        sums = [np.bincount(w.body, weights=a, minlength=nb) for a in (*fp, *fv)]
        return {name: (float(sums[0][b] + sums[2][b]), float(sums[1][b] + sums[3][b]),
                       float(sums[0][b]), float(sums[1][b])) for b, name in enumerate(w.bodies)}

    def _wall_fields(self, t: float) -> None:
        """Positions, velocities and g - a_w of the wall particles at time t [s]: each body
        moves rigidly as the case's wall_motion says."""
        w = self.walls
        self._g_wall[:] = 0.0
        self.case.add_body_force(w.pos, self._g_wall)
        if not self._moving:
            return
        for b, body in enumerate(w.bodies):
            dx, dy, u, v, ax, ay = self.case.wall_motion(body, t)
            sel = w.body == b
            w.pos[0, sel] = w.pos0[0, sel] + dx
            w.pos[1, sel] = w.pos0[1, sel] + dy
            w.vel[0, sel], w.vel[1, sel] = u, v
            self._g_wall[0, sel] -= ax
            self._g_wall[1, sel] -= ay

    def rates(self, data, mass, out, t: float = 0.0) -> np.ndarray:
        """d(x, y, u, v, rho)/dt at the state ``data`` (5, N) and time t [s] (for moving
        walls), body force included."""
        t0 = perf_counter()
        w = self.walls
        if w is not None and self._moving:
            self._wall_fields(t)
        self.nlist.wrap(data[0:2])
        nl = self.nlist.update(data[0:2], w)
        t1 = perf_counter()
        _pressure_and_volume(data, mass, self.c0, self.rho0, self._tait, self._eos.p_min, self._p,
                             self._vol)
        if not self._reuse_gradient:  # density_gradient = first_stage skips stages 2-4
            _density_gradient(data, self._vol, nl.ptr, nl.idx, nl.period, self.h, self._grho)
        t2 = perf_counter()
        du = self._du
        if du is not None:
            _transport_correction(data, self._vol, mass, nl.ptr, nl.idx, nl.period, self.h,
                                  self.model.background_pressure * self.h / (8.0 * self.c0), du)
        elif self._shift_source is not None:  # timed by the simulation as the shifter's
            du = self._shift_source(data, t)
            t2 = perf_counter()
        if self._p_mean is not None:
            _neighbour_mean_pressure(data, self._p, nl.ptr, nl.idx, nl.period, self.h,
                                     self._p_mean)
        t25 = perf_counter()
        if w is not None:
            _wall_extrapolation(data, self._p, nl.period, w.pos[0], w.pos[1], nl.fluid_ptr,
                                nl.fluid_idx, self._g_wall[0], self._g_wall[1], w.vel,
                                self._wall_terms, w.p, w.rho, w.vvisc)
            wall = (w.p, w.rho, w.vel, w.vvisc)
        else:
            wall = None
        t3 = perf_counter()
        _rates(data, self._vol, nl.ptr, nl.idx, nl.period, nl.wall_terms, wall, self._rate_terms,
               self._p, self._grho, du, self._shift_terms, self._p_mean, out)
        self.case.add_body_force(data[0:2], out[2:4])
        t4 = perf_counter()
        tm = self.timings
        tm["neighbor_search"] += t1 - t0
        tm["density_gradient_pass"] += t2 - t1
        if self._auxiliary:
            tm["auxiliary_pass"] += t25 - t2
        if w is not None:
            tm["wall_extrapolation"] += t3 - t25
        tm["rate_pass"] += t4 - t3
        return out

    def step(self, state, dt: float) -> None:
        """One step of size dt [s], in place: classical RK4, or the midpoint predictor-corrector
        (predict y0 + dt/2 f(y0), correct with f there: y0 + dt f(y_half); docs/equations.md
        §4.3)."""
        start = perf_counter()
        y0, ys, acc, k = self._y0, self._ys, self._acc, self._k
        t = self.t
        y0[:] = state.data
        self.rates(y0, state.mass, k, t)                      # k1
        rk4 = self.integrator == "rk4"
        _rk4_stage(y0, k, acc, ys, dt / 6.0 if rk4 else 0.0, 0.5 * dt, True)
        self._reuse_gradient = self.density_gradient == "first_stage"
        try:
            self.rates(ys, state.mass, k, t + 0.5 * dt)       # k2
            if rk4:
                _rk4_stage(y0, k, acc, ys, dt / 3.0, 0.5 * dt, False)
                self.rates(ys, state.mass, k, t + 0.5 * dt)   # k3
                _rk4_stage(y0, k, acc, ys, dt / 3.0, dt, False)
                self.rates(ys, state.mass, k, t + dt)         # k4
        finally:
            self._reuse_gradient = False
        _rk4_final(y0, k, acc, dt / 6.0 if rk4 else dt, state.data)  # midpoint: acc = 0
        self.nlist.wrap(state.data[0:2])
        self.t = t + dt
        if self.walls is not None and self._moving:
            self._wall_fields(self.t)  # the walls where the fluid now is, for shifting
        if self.walls is not None and self.wall_return == "mirror":
            nl = self.nlist.update(state.pos, self.walls)
            self._returned += return_from_walls(state.data, nl, self.walls, self._exposed,
                                                returned=self._returned_flags)
        self._step_s += perf_counter() - start


@hookimpl
def shiftbench_register_solvers():
    return [WCSPH]


def _rates_check():
    """One right-hand side of a jittered, moving patch: the density-gradient and rate passes
    against their Python source."""
    from shiftbench.selfcheck import patch_neighbors, python_reference, sample_patch
    pos, h = sample_patch()
    n = pos.shape[1]
    rng = np.random.default_rng(5)
    data = np.vstack([pos, 0.1 * rng.standard_normal((2, n)), 1000.0 + rng.standard_normal(n)])
    nl = patch_neighbors(pos, h)
    p, vol, grho = np.empty(n), np.empty(n), np.empty((2, n))
    _pressure_and_volume(data, np.full(n, 10.0), 20.0, 1000.0, True, -np.inf, p, vol)
    got, expected = python_reference(_density_gradient, [data, vol, nl.ptr, nl.idx, None, h, grho],
                                     (6,))
    model = tuple(RateTerms(h, 20.0, 1000.0, 0.02, 0.1, True, 0.0, False))
    rates = python_reference(_rates, [data, vol, nl.ptr, nl.idx, None, None, None, model, p,
                                      expected[0], None, (False, False, 0), None,
                                      np.empty((5, n))], (13,))
    return got + rates[0], expected + rates[1]


@hookimpl
def shiftbench_compiled_checks():
    from shiftbench.selfcheck import CompiledCheck
    return [CompiledCheck("wcsph right-hand side, open", _rates_check)]
