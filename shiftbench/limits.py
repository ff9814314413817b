"""What a run may ask of this machine, checked before anything is built: samples, memory,
particle-steps."""
from __future__ import annotations

import math
import os

from shiftbench.api import ParameterError


#: a run writes at most this many time-series samples
MAX_SAMPLES = 100_000


def check_sampling(case, sample_dt: float) -> None:
    """sample_dt finite, > 0 and giving at most MAX_SAMPLES samples (ParameterError)."""
    if not (isinstance(sample_dt, (int, float)) and math.isfinite(sample_dt) and sample_dt > 0):
        raise ParameterError(f"sample_dt must be a finite number > 0, got {sample_dt!r}")
    count = case.t_end / sample_dt
    if count > MAX_SAMPLES:
        raise ParameterError(
            f"sample_dt = {sample_dt:g} s gives {count:.3g} samples for t_end = {case.t_end:g} s "
            f"(at most {MAX_SAMPLES}); use sample_dt >= {case.t_end / MAX_SAMPLES:.3g} s")


#: a generous memory estimate per particle (state and RK4 copies, neighbour list, kernel
#: sums, an implicit system) [bytes]: the largest measured is niips's global system, 2,062
#: per added particle at 31k-126k particles and 2,414 at 20k (docs/results.md, "Memory")
BYTES_PER_PARTICLE = 4096
#: particle-steps beyond which a run takes days on a workstation
MAX_PARTICLE_STEPS = 5e10
#: set (to 1) to run what the size check refuses (`--allow-large`)
ALLOW_LARGE = "SHIFTBENCH_ALLOW_LARGE"


def available_memory() -> float:
    """Bytes of memory available now (Linux MemAvailable; elsewhere the total, or inf)."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024.0
    except OSError:
        pass
    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return math.inf


def estimated_steps(case, solver=None) -> float:
    """Time steps to t_end, before anything is built: at the solver's planned time step, or
    at CFL 1 (dt = h / c0) without a solver."""
    dt = solver.planned_time_step(case) if solver is not None else case.h / case.c0
    return case.t_end / dt if dt > 0 else math.inf


def check_size(case, solver=None) -> None:
    """Refuse, with the numbers, a run that cannot fit this machine's memory or would take
    days, before anything is built (unless SHIFTBENCH_ALLOW_LARGE=1)."""
    n = case.estimated_particles()
    if n is None or os.environ.get(ALLOW_LARGE, "").strip() not in ("", "0"):
        return
    need, have = n * BYTES_PER_PARTICLE, available_memory()
    steps = estimated_steps(case, solver)
    if need > 0.7 * have:
        raise ParameterError(
            f"{case.name} at dx = {case.dx:g} m needs about {n:.3g} particles and "
            f"{need / 2**30:.1f} GiB; this machine has {have / 2**30:.1f} GiB available "
            "(--allow-large to try anyway)")
    if n * steps > MAX_PARTICLE_STEPS:
        raise ParameterError(
            f"{case.name} at dx = {case.dx:g} m is about {n:.3g} particles x {steps:.3g} steps "
            f"= {n * steps:.2g} particle-steps, days of computing (--allow-large to run it)")
