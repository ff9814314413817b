"""Follow two particles of a dam-break run step by step (the tracing of README.md, "Why
lniips[on_rise=stop] diverges at H/dx = 100").

    python -m shiftbench_cases.dam_break.trace_pair --H-over-dx 100 \\
        --shifter "lniips[on_rise=stop]" --pair 5394 7398 --output pair.jsonl

The run is stepped exactly as ``shiftbench run`` steps it (the same sample instants, so the
same shortened steps; one thread), and one JSON line per step is written while the two are
closer than ``--within`` dx (and every 100th step otherwise): their distance [dx], positions
and velocities, the shift each got after the step [dx] and whether the shifter flagged them.
It ends where the run ends, with the divergence's message if it diverges.
"""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m shiftbench_cases.dam_break.trace_pair")
    parser.add_argument("--H-over-dx", type=float, default=100.0)
    parser.add_argument("--shifter", default="lniips[on_rise=stop]")
    parser.add_argument("--pair", type=int, nargs=2, required=True, metavar=("I", "J"))
    parser.add_argument("--within", type=float, default=0.3, help="log every step below [dx]")
    parser.add_argument("--output", required=True)
    args = parser.parse_args(argv)

    import numba

    from shiftbench.registry import load
    from shiftbench.simulation import Simulation, reading_instants, sample_times, warm_up
    from shiftbench.spec import RunSpec, build_components, parse_variant
    numba.set_num_threads(1)
    method, params = parse_variant(args.shifter)
    registry = load()
    case_cls = registry.get("cases", "dam_break")
    spec = RunSpec("dam_break", method, case_params={"H_over_dx": args.H_over_dx},
                   shifter_params=params, sample_dt=case_cls.sample_dt)
    case, solver, shifter = build_components(registry, spec)
    warm_up(case, solver, shifter)
    sim = Simulation(case, solver, shifter)
    a, b = args.pair
    if max(a, b) >= sim.state.n:
        print(f"trace_pair: the run has {sim.state.n} particles", file=sys.stderr)
        return 2
    shifted = {"dr": None}
    shift_after_step = sim._shift_after_step

    def shift_and_keep(dt):  # the pair's shift after the step, read around the core's own
        before = sim.state.data[0:2, [a, b]].copy()
        out = shift_after_step(dt)
        shifted["dr"] = ((sim.state.data[0:2, [a, b]] - before) / case.dx).T.tolist()
        return out
    sim._shift_after_step = shift_and_keep

    with open(args.output, "w") as log:
        def on_step(dt):
            d = sim.state.data
            r = float(np.hypot(*(d[0:2, a] - d[0:2, b])) / case.dx)
            if r < args.within or sim.step % 100 == 0:
                flagged = getattr(sim.last, "flagged", None)
                log.write(json.dumps({
                    "step": sim.step, "t": sim.t, "r_dx": r, "a": d[0:4, a].tolist(),
                    "b": d[0:4, b].tolist(), "shift_dx": shifted["dr"],
                    "flagged": None if flagged is None else [bool(flagged[a]), bool(flagged[b])],
                }) + "\n")
            shifted["dr"] = None

        targets = sample_times(case.t_end, spec.sample_dt,
                               (*case.sample_instants, *reading_instants(case)))
        try:
            for target in targets[1:]:
                sim.advance_to(target, on_step)
        except FloatingPointError as exc:  # api.Diverged
            print(f"diverged at t = {sim.t:.6g} s, step {sim.step}: {exc}")
            return 1
    print(f"completed: {sim.step} steps to t = {sim.t:g} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
