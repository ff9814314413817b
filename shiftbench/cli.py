"""Command line: ``shiftbench list | run``.

Bad input is reported as one line on stderr with exit code 2, never a traceback.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from shiftbench import results
from shiftbench.api import ParameterError
from shiftbench.registry import KINDS, load
from shiftbench.runner import RunSpec, build_components, execute, versions

EXIT_USAGE = 2


class UsageError(Exception):
    """Bad command-line input: printed as one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line instead of usage + message
        raise UsageError(message)


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="shiftbench", description="Benchmark particle-shifting methods for WCSPH.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    ls = sub.add_parser("list", help="list registered shifters, cases and solvers")
    ls.add_argument("kind", nargs="?", choices=sorted(KINDS), help="only this kind")
    ls.add_argument("-v", "--verbose", action="store_true", help="show parameters")

    run = sub.add_parser("run", help="run a case with one or more shifters")
    run.add_argument("case", help="case name (see `shiftbench list cases`)")
    run.add_argument("--shifter", action="append", required=True, metavar="NAME",
                     help="shifting method; repeat to run several one after the other")
    run.add_argument("--solver", default="wcsph", help="solver name (default wcsph)")
    run.add_argument("--dx", type=float, help="particle spacing [m] (case.dx)")
    run.add_argument("--t-end", type=float, help="end time [s] (case.t_end)")
    run.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                     help="component.parameter=value, component = case, solver or a shifter name")
    run.add_argument("--repeat", type=int, default=1, help="repetitions of each run (default 1)")
    run.add_argument("--threads", type=int, default=None,
                     help="numba threads (default: all cores)")
    run.add_argument("--sample-dt", type=float, default=0.05, help="sampling interval [s]")
    run.add_argument("--output", default="shiftbench-results", help="output folder")
    run.add_argument("--quiet", action="store_true", help="no progress bar or run lines")
    return p


def _cmd_list(args, registry) -> int:
    for kind in [args.kind] if args.kind else list(KINDS):
        print(f"{kind}:")
        entries = registry.entries[kind].values()
        if not entries:
            print("  (none)")
        width = max((len(e.name) for e in entries), default=0)
        for e in entries:
            print(f"  {e.name:<{width}}  [{e.origin}]  {e.cls.description}")
            if args.verbose:
                for key, spec in e.cls.parameters.items():
                    print(f"      {key} = {spec.describe()}")
    return 0


def _parse_params(items: list[str], shifters: list[str]) -> dict[str, dict[str, str]]:
    """--param component.key=value -> {component: {key: value}} (values still strings)."""
    out: dict[str, dict[str, str]] = {}
    for item in items:
        key, sep, value = item.partition("=")
        comp, dot, name = key.partition(".")
        if not sep or not dot or not comp or not name:
            raise UsageError(f"--param expects component.parameter=value, got '{item}'")
        if comp not in ("case", "solver", *shifters):
            raise UsageError(f"--param component '{comp}' is not case, solver or a shifter "
                             f"of this run ({', '.join(shifters)})")
        out.setdefault(comp, {})[name] = value
    return out


def _specs(args, registry) -> list[RunSpec]:
    if args.dx is not None and not args.dx > 0:
        raise UsageError(f"--dx must be > 0, got {args.dx:g}")
    if args.t_end is not None and not args.t_end > 0:
        raise UsageError(f"--t-end must be > 0, got {args.t_end:g}")
    if args.repeat < 1:
        raise UsageError(f"--repeat must be >= 1, got {args.repeat}")
    if not args.sample_dt > 0:
        raise UsageError(f"--sample-dt must be > 0, got {args.sample_dt:g}")
    registry.get("cases", args.case)
    registry.get("solvers", args.solver)
    for name in args.shifter:
        registry.get("shifters", name)
    params = _parse_params(args.param, args.shifter)
    case_params = dict(params.get("case", {}))
    if args.dx is not None:
        case_params["dx"] = args.dx
    if args.t_end is not None:
        case_params["t_end"] = args.t_end
    specs = []
    for rep in range(args.repeat):  # interleave methods so machine drift hits all alike
        for name in dict.fromkeys(args.shifter):
            spec = RunSpec(args.case, name, args.solver, case_params,
                           params.get("solver", {}), params.get(name, {}), rep, args.sample_dt)
            build_components(registry, spec)  # validates every parameter before any run
            specs.append(spec)
    return specs


def _cmd_run(args, registry) -> int:
    specs = _specs(args, registry)
    threads = args.threads
    if threads is not None and threads < 1:
        raise UsageError(f"--threads must be >= 1, got {threads}")
    import numba
    if threads is None:
        threads = numba.config.NUMBA_NUM_THREADS
    elif threads > numba.config.NUMBA_NUM_THREADS:
        raise UsageError(f"--threads {threads} exceeds the {numba.config.NUMBA_NUM_THREADS} "
                         "threads numba can use here")
    out = Path(args.output)
    try:
        results.check_writable(out)
    except OSError as exc:
        raise UsageError(f"cannot write to output folder '{out}': {exc.strerror or exc}") from None
    results.append_meta(out, {
        "command": " ".join(["shiftbench", *sys.argv[1:]]), "argv": sys.argv,
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "threads": threads,
        "runs": [{"case": s.case, "shifter": s.shifter, "solver": s.solver,
                  "case_params": s.case_params, "solver_params": s.solver_params,
                  "shifter_params": s.shifter_params, "repeat": s.repeat,
                  "sample_dt": s.sample_dt} for s in specs],
        "versions": versions(),
    })
    progress = not args.quiet and sys.stderr.isatty()
    done = 0
    try:
        for spec in specs:
            rows, summary, snapshots = execute(registry, spec, threads, progress=progress)
            results.write_snapshots(out, summary["run_id"], snapshots)
            results.append_run(out, rows, summary)
            done += 1
            if not args.quiet:
                last = rows[-1]
                print(f"{summary['run_id']}: {summary['status']}, {summary['n_particles']} "
                      f"particles, {summary['n_steps']} steps, wall {summary['wall_s']:.2f} s "
                      f"(compile {summary['compile_s']:.1f} s), t = {last['t']:g} s: "
                      f"axis errors {100 * last['axis_error_a']:.2f} % / "
                      f"{100 * last['axis_error_b']:.2f} %, energy error "
                      f"{100 * last['mechanical_energy_error']:.2f} %", flush=True)
    except KeyboardInterrupt:
        print(f"shiftbench: interrupted; {done} completed run(s) kept in {out}", file=sys.stderr)
        return 130
    if not args.quiet:
        print(f"tables written to {out}/ ({results.TIMESERIES}, {results.SUMMARY}, {results.META})")
    return 0


def main(argv: list[str] | None = None) -> int:
    try:
        args = _parser().parse_args(argv)
        registry = load()
        return {"list": _cmd_list, "run": _cmd_run}[args.command](args, registry)
    except (UsageError, ParameterError) as exc:
        print(f"shiftbench: error: {exc}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
