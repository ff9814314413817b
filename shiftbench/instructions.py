"""Instruction counts: a cost a busy machine cannot distort (docs/usage.md, "Instruction
counts").

CPU seconds depend on what else runs (caches, frequency, spinning threads); the number of
instructions a run executes does not. valgrind's callgrind counts them: each configuration's
first ``steps`` time steps after the warm-up, one thread, as the difference of two processes
under callgrind that are alike but for those steps (0 and ``steps`` steps: start-up, imports
and the warm-up cancel). Two processes alike differ by about 1e7 instructions (0.2 % of the
start-up): a window of 1e9 instructions or more (at 1,264 particles, 50 steps) keeps that
within about 1 %.

valgrind cannot run the AVX-512 code numba compiles for this machine's CPU and would report a
different CPU, so that numba would compile again under emulation (many minutes): the counted
code is compiled for a fixed target (``TARGET``, AVX2) into a cache folder of its own, natively,
before counting. The counts are therefore of that code, not of the code the CPU times come from;
the ratios between methods are what they are for.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from dataclasses import asdict

from shiftbench import compiled
from shiftbench.spec import RunSpec

#: the compile target of the counted code: AVX2 without AVX-512, which valgrind runs
TARGET = {"NUMBA_CPU_NAME": "haswell",
          "NUMBA_CPU_FEATURES": "+64bit,+avx,+avx2,+bmi,+bmi2,+cmov,+cx16,+cx8,+f16c,+fma,+fxsr,"
                                "+lzcnt,+mmx,+movbe,+pclmul,+popcnt,+sahf,+sse,+sse2,+sse3,"
                                "+sse4.1,+sse4.2,+ssse3,+xsave"}
#: the summary columns a count adds
COLUMNS = ("instructions_per_step", "instructions_steps", "instructions_target")

_CHILD = """
import json, sys
from shiftbench.registry import load
from shiftbench.simulation import Simulation, warm_up
from shiftbench.spec import RunSpec, build_components
spec, steps, dirs = RunSpec(**json.loads(sys.argv[1])), int(sys.argv[2]), json.loads(sys.argv[3])
case, solver, shifter = build_components(load(dirs), spec)
warm_up(case, solver, shifter)
sim = Simulation(case, solver, shifter)
for _ in range(steps):
    sim.advance(sim.dt)
"""


class Unavailable(Exception):
    """valgrind is not installed, or a counting process failed."""


def valgrind() -> str:
    path = shutil.which("valgrind")
    if path is None:
        raise Unavailable("--count-instructions needs valgrind (callgrind), which is not "
                          "installed here (e.g. apt-get install valgrind)")
    return path


def _env() -> dict:
    cache = compiled.root().parent / f"{compiled.root().name}-callgrind"
    return {**os.environ, **TARGET, "NUMBA_CACHE_DIR": str(cache), "NUMBA_NUM_THREADS": "1",
            "PYTHONHASHSEED": "0"}


def _child(spec: RunSpec, steps: int, plugins_dirs) -> list[str]:
    return [sys.executable, "-c", _CHILD, json.dumps(asdict(spec), default=str), str(steps),
            json.dumps([str(d) for d in plugins_dirs])]


def count(spec: RunSpec, steps: int, plugins_dirs=()) -> dict:
    """Instructions per time step of ``spec``'s first ``steps`` steps: the COLUMNS of its
    summary row. Slow: both counting processes run some 50x slower than natively (about a
    minute each at a thousand particles)."""
    tool, env = valgrind(), _env()
    # compile for TARGET natively first (one writer: nothing else counts at this moment)
    done = subprocess.run(_child(spec, 1, plugins_dirs), env=env, capture_output=True, text=True)
    if done.returncode != 0:
        raise Unavailable(f"the run failed before counting: {_last_line(done.stderr)}")
    # the two counts at once: an instruction count does not depend on the load
    procs = [subprocess.Popen([tool, "--tool=callgrind", "--callgrind-out-file=/dev/null",
                               *_child(spec, k, plugins_dirs)], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
             for k in (0, steps)]
    totals = []
    try:
        for proc in procs:
            _, err = proc.communicate()
            found = re.findall(r"Collected\s*:\s*(\d+)", err)
            if proc.returncode != 0 or not found:
                raise Unavailable(f"callgrind failed (exit {proc.returncode}): {_last_line(err)}")
            totals.append(int(found[-1]))
    finally:  # Ctrl-C, SIGTERM or a failed count: no valgrind is left running for minutes
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    return {"instructions_per_step": (totals[1] - totals[0]) / steps,
            "instructions_steps": steps,
            "instructions_target": f"callgrind, {TARGET['NUMBA_CPU_NAME']}, 1 thread"}


def _last_line(text: str) -> str:
    lines = [ln for ln in text.strip().splitlines() if ln.strip()]
    return lines[-1][:300] if lines else "no message"
