"""The threading table: numba threading layer x OpenMP wait policy x threads, on an idle
machine and with one core kept busy by another process (python tests/benchmarks/threads_table.py).

Each cell runs a child process that loads the compiled code (warm-up untimed), then times
``--steps`` steps of the droplet with ``lniips`` (the Table II case) and reports wall seconds
and CPU seconds of the whole process (every thread). Run it alone: it is a timing.
"""
from __future__ import annotations

import argparse
import itertools
import json
import os
import subprocess
import sys

CHILD = r"""
import json, sys, time
import numba
from shiftbench import registry
from shiftbench.simulation import Simulation, warm_up
from shiftbench.spec import RunSpec, build_components
dx, steps, shifter = float(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
reg = registry.load()
spec = RunSpec("oscillating_droplet", shifter, case_params={"dx": dx})
case, solver, sh = build_components(reg, spec)
warm_up(case, solver, sh)
sim = Simulation(case, solver, sh)
sim.advance(sim.dt)
w, c = time.perf_counter(), time.process_time()
for _ in range(steps):
    sim.advance(sim.dt)
print(json.dumps({"wall_s": time.perf_counter() - w, "cpu_s": time.process_time() - c,
                  "layer": numba.threading_layer(), "particles": sim.state.n}))
"""


def cell(layer, wait, threads, loaded, dx, steps, shifter):
    env = {**os.environ, "NUMBA_THREADING_LAYER": layer, "NUMBA_NUM_THREADS": str(threads)}
    env.pop("OMP_WAIT_POLICY", None)
    if wait != "default":
        env["OMP_WAIT_POLICY"] = wait
    burner = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if loaded else None
    try:
        out = subprocess.run([sys.executable, "-c", CHILD, str(dx), str(steps), shifter],
                             env=env, capture_output=True, text=True, check=True)
    finally:
        if burner is not None:
            burner.kill()
            burner.wait()
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dx", type=float, default=0.01)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--shifter", default="lniips")
    args = ap.parse_args()
    print("| layer | OMP_WAIT_POLICY | threads | machine | wall s | CPU s | CPU / wall |")
    print("|---|---|---|---|---|---|---|")
    for loaded, layer, wait, threads in itertools.product(
            (False, True), ("omp", "workqueue"), ("default", "passive"), (1, 2)):
        if layer == "workqueue" and wait == "passive":
            continue  # the wait policy is OpenMP's: no effect on workqueue
        r = cell(layer, wait, threads, loaded, args.dx, args.steps, args.shifter)
        print(f"| {r['layer']} | {wait} | {threads} | {'one core busy' if loaded else 'idle'} "
              f"| {r['wall_s']:.2f} | {r['cpu_s']:.2f} | {r['cpu_s'] / r['wall_s']:.2f} |",
              flush=True)


if __name__ == "__main__":
    main()
