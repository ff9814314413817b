"""Field values at probe points: the Shepard (kernel-normalised) mean over fluid and wall
particles, as a pressure gauge on a wall reads them (docs/equations.md §9).

    f(x_k) = sum_j f_j V_j W(|x_k - x_j|) / sum_j V_j W(|x_k - x_j|)

Brute force over all particles (no neighbour list): cases call it once per sample for at
most a few hundred probes, which costs a few milliseconds at 10^5 particles. ``WindowMean``
averages such a reading (or any number) over a time window, for a case's windowed metrics.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

from shiftbench import kernels


@njit(cache=True, parallel=True)
def _shepard(px, py, x, y, vol, f, h, out):
    reach2 = (kernels.SUPPORT * h) ** 2
    for k in prange(px.shape[0]):
        num = 0.0
        den = 0.0
        for j in range(x.shape[0]):
            dx = px[k] - x[j]
            dy = py[k] - y[j]
            r2 = dx * dx + dy * dy
            if r2 < reach2:
                wj = vol[j] * kernels.w(np.sqrt(r2), h)
                num += f[j] * wj
                den += wj
        out[k] = num / den if den > 0.0 else np.nan


def shepard_mean(points: np.ndarray, state, fluid_values: np.ndarray,
                 wall_values: np.ndarray | None, h: float) -> np.ndarray:
    """Shepard mean at ``points`` (2, M) [m] of a field given on the fluid particles (N,) and,
    if the state has walls, on the wall particles (Nw,); NaN where no particle is within 2h."""
    pos, vol, f = state.pos, state.volume, np.asarray(fluid_values, dtype=np.float64)
    if state.walls is not None and wall_values is not None:
        pos = np.concatenate([pos, state.walls.pos], axis=1)
        vol = np.concatenate([vol, state.walls.vol])
        f = np.concatenate([f, np.asarray(wall_values, dtype=np.float64)])
    pts = np.ascontiguousarray(points, dtype=np.float64)
    out = np.empty(pts.shape[1])
    _shepard(pts[0], pts[1], np.ascontiguousarray(pos[0]), np.ascontiguousarray(pos[1]),
             np.ascontiguousarray(vol), np.ascontiguousarray(f), float(h), out)
    return out


class WindowMean:
    """The mean and standard deviation of a sampled quantity (a number or an array, e.g. a
    probe profile) over the samples whose instant lies in the window [start, end] (a case's
    ``windowed`` metric).

    ``add(t, value)`` counts each instant once and in time order: a second call at the same
    (or an earlier) t leaves the statistics as they are, so a measure() that is called again
    at one sample does not change what the window averaged.
    """

    def __init__(self, start: float, end: float, shape: tuple[int, ...] = (),
                 tolerance: float = 1e-9) -> None:
        self.start, self.end, self.tolerance = start, end, tolerance
        self.n = 0
        self.last: float | None = None
        self._sum = np.zeros(shape)
        self._sum2 = np.zeros(shape)

    def add(self, t: float, value) -> None:
        if not self.start - self.tolerance <= t <= self.end + self.tolerance:
            return
        if self.last is not None and t <= self.last + self.tolerance:
            return
        self.last = t
        self.n += 1
        self._sum += value
        self._sum2 += value * value

    @property
    def mean(self):
        """The window's mean so far; NaN before its first sample."""
        return self._sum / self.n if self.n else np.full_like(self._sum, np.nan)

    @property
    def std(self):
        """The standard deviation over the window's samples so far (population); NaN before
        the first."""
        if not self.n:
            return np.full_like(self._sum, np.nan)
        mean = self._sum / self.n
        return np.sqrt(np.maximum(self._sum2 / self.n - mean * mean, 0.0))
