"""Command line: ``shiftbench list | run | suite | collect | report | check-plugin | cache``.

Bad input is reported as one line on stderr with exit code 2, never a traceback.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from shiftbench import __version__, api, compiled, results, signals
from shiftbench.api import ParameterError
from shiftbench.registry import KINDS, load
from shiftbench.limits import ALLOW_LARGE
from shiftbench.provenance import ORDER_ENV, versions
from shiftbench.spec import RunSpec, canonical, parse_variant, unique

EXIT_USAGE = 2


class UsageError(Exception):
    """Bad command-line input: printed as one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line instead of usage + message
        raise UsageError(message)


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="shiftbench", description="Benchmark particle-shifting methods for WCSPH.")
    p.add_argument("--version", action="version", version=f"shiftbench {__version__} (plugin API {api.API_VERSION})")
    common = _Parser(add_help=False)
    common.add_argument("--plugins-dir", action="append", default=[], metavar="DIR",
                        help="also load every *.py file in DIR as a plugin")
    common.add_argument("--block", action="append", default=[], metavar="NAME",
                        help="leave out this plugin or shifter/case/solver name")
    common.add_argument("--allow-large", action="store_true",
                        help="run what does not seem to fit this machine (memory, days)")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    def add(name, **kw):
        return sub.add_parser(name, parents=[common], **kw)

    ls = add("list", help="list registered shifters, cases and solvers, or the suites")
    ls.add_argument("kind", nargs="?", choices=[*sorted(KINDS), "suites"],
                    help="only this kind; suites: each suite's runs and time per profile")
    ls.add_argument("-v", "--verbose", action="store_true", help="show parameters")

    run = add("run", help="run a case with one or more shifters")
    run.add_argument("case", help="case name (see `shiftbench list cases`)")
    run.add_argument("--shifter", action="append", required=True, metavar="NAME",
                     help="shifting method, or a variant NAME[key=value,...] run under that "
                          "label; repeat to run several one after the other")
    run.add_argument("--solver", default="wcsph", help="solver name (default wcsph)")
    run.add_argument("--dx", type=float, help="particle spacing [m] (case.dx)")
    run.add_argument("--t-end", type=float, help="end time [s] (case.t_end)")
    run.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                     help="component.parameter=value, component = case, solver or a shifter name")
    run.add_argument("--repeat", type=int, default=1, help="repetitions of each run (default 1)")
    run.add_argument("--threads", type=int, default=None,
                     help="numba threads (default: all cores)")
    run.add_argument("--sample-dt", type=float, default=None,
                     help="sampling interval [s] (default: the case's)")
    run.add_argument("--output", default="shiftbench-results", help="output folder")
    run.add_argument("--quiet", action="store_true", help="no progress bar or run lines")
    run.add_argument("--baseline", metavar="LABEL",
                     help="method the report divides CPU times by (default: the no-op shifter)")
    run.add_argument("--timeout", type=float, metavar="SECONDS",
                     help="wall-clock limit per run; a run over it is recorded as 'timeout'")
    run.add_argument("--vtk", action="store_true",
                     help="also write the particle snapshots as VTK files (OUTPUT/vtk, ParaView)")
    run.add_argument("--count-instructions", type=int, metavar="STEPS",
                     help="also count the instructions of each configuration's first STEPS "
                          "steps with valgrind (slow: about a minute per 1k-particle config)")

    su = add("suite", help="run a suite (built-in name or TOML run file), then report")
    su.add_argument("suite", nargs="?",
                    help="suite name (see the cases' suites; 'all' = every case's main suite) "
                         "or path of a .toml run file")
    su.add_argument("--config", metavar="FILE", help="the suite's TOML run file (instead of SUITE)")
    prof = su.add_mutually_exclusive_group()
    prof.add_argument("--quick", dest="profile", action="store_const", const="quick",
                      help="the suite's profile 'quick', where it defines one (a suite's "
                      "default_profile applies without a profile flag)")
    prof.add_argument("--paper", dest="profile", action="store_const", const="paper",
                      help="the suite's profile 'paper', where it defines one")
    prof.add_argument("--profile", dest="profile", help="another profile of the run file")
    su.add_argument("--all", action="store_true", help="every registered shifter")
    su.add_argument("--shifter", action="append", metavar="NAME",
                    help="only these shifters (or variants NAME[key=value,...])")
    su.add_argument("--baseline", metavar="LABEL", help="method relative CPU times divide by")
    su.add_argument("--timeout", type=float, metavar="SECONDS",
                    help="wall-clock limit per run (default: the suite file's 'timeout', none)")
    su.add_argument("--repeat", type=int, help="repetitions (default from the run file)")
    su.add_argument("--threads", type=int, help="numba threads (default from the run file)")
    su.add_argument("--output", help="output folder (default shiftbench-results/SUITE-PROFILE)")
    su.add_argument("--force", action="store_true", help="rerun runs that are already complete")
    su.add_argument("--no-report", action="store_true", help="do not write DIR/report")
    su.add_argument("--no-figures", action="store_true",
                    help="the report's tables and pages without figures (seconds, not minutes)")
    su.add_argument("--pdf", action="store_true",
                    help="the report's figures also as PDF files (vector, for papers)")
    su.add_argument("--ranking-reference", metavar="SCORECARD_CSV",
                    help="a scorecard.csv to compare the report's ranking with (a rank "
                         "correlation per case; e.g. reports/scorecard/scorecard.csv)")
    su.add_argument("--vtk", action="store_true",
                    help="also write the particle snapshots as VTK files (DIR/vtk, ParaView)")
    su.add_argument("--count-instructions", type=int, metavar="STEPS",
                    help="also count the instructions of each configuration's first STEPS "
                         "steps with valgrind; relative_cpu gains relative_instructions")
    su.add_argument("--allow-many", action="store_true",
                    help="run suites of more than 500 runs")
    su.add_argument("--quiet", action="store_true", help="no progress bar or run lines")
    par = su.add_argument_group("many workers (docs/usage.md, 'Suites on many workers')")
    par.add_argument("--jobs", type=int, metavar="N",
                     help="run the suite's cells in N worker processes on this machine "
                          "(threads per worker: cores / N unless --threads)")
    par.add_argument("--executor", choices=("local", "slurm"),
                     help="where cells run: this machine (default) or a SLURM job array "
                          "(submitit)")
    par.add_argument("--parallel-config", metavar="FILE",
                     help="TOML with a [slurm] table: partition, time (min), cpus_per_task, "
                          "array_parallelism, account, qos, mem, constraint, "
                          "additional_parameters, setup")
    par.add_argument("--dry-run", action="store_true",
                     help="print what would run and a least time, run nothing (with --executor "
                          "slurm: the job-array script, submit nothing)")
    par.add_argument("--status", action="store_true",
                     help="merge what the workers wrote and show cells done / failed / waiting")

    col = add("collect", help="merge the worker shards of a results folder into its tables")
    col.add_argument("results", help="results folder (with shards/)")

    chk = add("check-plugin", help="run the conformance checks on a shifter or a case")
    chk.add_argument("name", help="shifter or case name")

    cac = add("cache", help="where numba's compiled-code cache is, its size and last check")
    cac.add_argument("action", nargs="?", choices=("show", "clear"), default="show",
                     help="show (default) or clear: delete numba's compiled entries (no other file)")

    exp = add("export", help="particle snapshots of a results folder as VTK files (ParaView)")
    exp.add_argument("results", help="folder with snapshots/ (a run's or a suite's output)")
    exp.add_argument("--vtk", action="store_true", required=True,
                     help="VTU point files, one per run and instant, and a .pvd series per run")
    exp.add_argument("--output", help="where to write them (default RESULTS/vtk)")

    rep = add("report", help="tables and figures from a results folder")
    rep.add_argument("results", nargs="+",
                     help="folder with timeseries.parquet and summary.parquet; several are "
                          "reported as one (one scorecard across their cases; --output needed)")
    rep.add_argument("--output", help="report folder (default RESULTS/report)")
    rep.add_argument("--baseline", metavar="LABEL",
                     help="method relative CPU times divide by (default: as the runs declared)")
    rep.add_argument("--particle-field", action="append", default=[], metavar="FIELD",
                     choices=("speed", "p", "shift"),
                     help="also draw the particles coloured by this field (speed, p, shift); "
                          "repeat for several")
    rep.add_argument("--html", choices=("auto", "embed", "link"), default="auto",
                     help="index.html with the figures inside it (embed: one file), linking the "
                          "PNG files beside it (link: a small page), or inside while they total "
                          "at most 3.5 MB (auto, the default: a page under 5 MB)")
    rep.add_argument("--pdf", action="store_true",
                     help="also write every figure as a PDF file (vector, for papers)")
    rep.add_argument("--no-figures", action="store_true",
                     help="tables and pages only, no figures (most of a report's time)")
    rep.add_argument("--ranking-reference", metavar="SCORECARD_CSV",
                     help="a scorecard.csv (e.g. reports/scorecard/scorecard.csv) to compare "
                          "each case's ranking with: a rank correlation per case")
    return p


def _duration(seconds: float) -> str:
    if seconds < 90:
        return f"{seconds:.0f} s"
    return f"{seconds / 60:.0f} min" if seconds < 5400 else f"{seconds / 3600:.1f} h"


def _list_suites(registry) -> int:
    from shiftbench import suite
    print("suites (runs per profile; time: at least, at no-shifting's "
          f"{suite.PARTICLE_STEPS_PER_S / 1e6:g} M particle-steps/s on 2 cores, the first "
          "compile aside; shifting adds 5-120 %, more for the implicit methods on walls):")
    for row in suite.overview(registry):
        print(f"  {row['name']}  [{row['case']}]  {row['description']}")
        for profile, p in row["profiles"].items():
            label = (profile or "(no profile)") + (" (default)" if profile is not None
                                                   and profile == row["default_profile"] else "")
            if "error" in p:
                print(f"      {label}: cannot be planned here: {p['error']}")
            else:
                seconds = p["particle_steps"] / suite.PARTICLE_STEPS_PER_S
                needs = f" (needs SHIFTBENCH_KERNEL={p['kernel']})" if p.get("kernel") else ""
                print(f"      {label}: {p['runs']} run(s), {p['particle_steps']:.2g} "
                      f"particle-steps, >= {_duration(seconds)}{needs}")
    return 0


def _cmd_list(args, registry) -> int:
    if args.kind == "suites":
        return _list_suites(registry)
    if args.verbose:
        from shiftbench import API_VERSION
        print(f"shiftbench {__version__}, plugin API {API_VERSION}")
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
    if registry.unavailable:
        print("unavailable:")
        for u in registry.unavailable:
            print(f"  {u.name}  [{u.origin}]  {u.reason}")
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


def _variants(names: list[str], registry) -> list[tuple[str, dict[str, str]]]:
    """--shifter values (names or NAME[key=value,...]), checked against the registry."""
    variants = [parse_variant(v) for v in dict.fromkeys(names)]
    for name, _ in variants:
        registry.get("shifters", name)
    return variants


def _specs(args, registry) -> list[RunSpec]:
    if args.dx is not None and not args.dx > 0:
        raise UsageError(f"--dx must be > 0, got {args.dx:g}")
    if args.t_end is not None and not args.t_end > 0:
        raise UsageError(f"--t-end must be > 0, got {args.t_end:g}")
    if args.repeat < 1:
        raise UsageError(f"--repeat must be >= 1, got {args.repeat}")
    from shiftbench.suite import MAX_RUNS
    if args.repeat * len(dict.fromkeys(args.shifter)) > MAX_RUNS:
        raise UsageError(f"--repeat {args.repeat} x {len(dict.fromkeys(args.shifter))} shifter(s) "
                         f"is more than {MAX_RUNS} runs; write a suite and run it with --allow-many")
    if args.sample_dt is not None and not args.sample_dt > 0:
        raise UsageError(f"--sample-dt must be > 0, got {args.sample_dt:g}")
    sample_dt = args.sample_dt or registry.get("cases", args.case).sample_dt
    registry.get("solvers", args.solver)
    variants = _variants(args.shifter, registry)
    params = _parse_params(args.param, list(dict.fromkeys(n for n, _ in variants)))
    case_params = dict(params.get("case", {}))
    if args.dx is not None:
        case_params["dx"] = args.dx
    if args.t_end is not None:
        case_params["t_end"] = args.t_end
    specs = []
    for rep in range(args.repeat):  # interleave methods so machine drift hits all alike
        for name, extra in variants:
            spec = RunSpec(args.case, name, args.solver, case_params, params.get("solver", {}),
                           {**params.get(name, {}), **extra}, rep, sample_dt)
            specs.append(canonical(registry, spec))  # every parameter checked before any run
    return unique(specs, registry)


#: one-line notes about how the invocation will run, printed when it starts
_notes: list[str] = []


def _threads(requested: int | None, default: int | None = None) -> int:
    """--threads as given, else ``default`` (numba's thread count if None) but never more
    than the cores that are free now (machine.free_cores): threads beyond them spin
    instead of working and inflate every CPU time (docs/usage.md, "Threads")."""
    import numba
    from shiftbench import machine
    available = numba.config.NUMBA_NUM_THREADS
    if requested is None:
        wanted = min(available, default or available)
        free = machine.free_cores()
        if free < wanted:  # said once the input is checked (_record_invocation)
            _notes.append(f"{free} of {machine.affinity() or os.cpu_count()} core(s) free "
                          f"(load {os.getloadavg()[0]:.1f}): {free} thread(s) instead of "
                          f"{wanted} (--threads N to choose)")
            return free
        return wanted
    if requested < 1:
        raise UsageError(f"--threads must be >= 1, got {requested}")
    if requested > available:
        raise UsageError(f"--threads {requested} exceeds the {available} threads numba can use here")
    return requested


def _writable(out: Path) -> None:
    """The output folder can be written and the tables already in it are sound."""
    try:
        results.check_writable(out)
    except OSError as exc:
        raise UsageError(f"cannot write to output folder '{out}': {exc.strerror or exc}") from None
    results.check_tables(out)


def _record_invocation(out: Path, specs, threads: int, baseline: str | None, **extra) -> int:
    for note in dict.fromkeys(_notes):
        print(f"shiftbench: {note}", file=sys.stderr, flush=True)
    _notes.clear()
    order = results.append_meta(out, {
        "command": " ".join(["shiftbench", *sys.argv[1:]]), "argv": sys.argv,
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "threads": threads,
        "baseline": baseline, **extra,
        "runs": [{"case": s.case, "shifter": s.shifter, "solver": s.solver,
                  "case_params": s.case_params, "solver_params": s.solver_params,
                  "shifter_params": s.shifter_params, "repeat": s.repeat,
                  "sample_dt": s.sample_dt} for s in specs],
        "versions": versions(),
    })
    os.environ[ORDER_ENV] = str(order)  # this process's rows, and its workers'
    return order


def _execute_cells(registry, specs, args, settings, out: Path, baseline, timeout) -> int:
    """The suite's cells on local workers or a SLURM job array (shiftbench.executors);
    returns the number of cells run."""
    from shiftbench import executors
    from shiftbench.priming import prime_cache
    backend = args.executor or settings.get("executor", "local")
    jobs = args.jobs if args.jobs is not None else int(settings.get("jobs", 1))
    if jobs < 1:
        raise UsageError(f"--jobs must be >= 1, got {jobs}")
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    if backend == "local" and jobs > (cores or 1):
        raise UsageError(f"--jobs {jobs} exceeds the {cores} core(s) this process may use: "
                         "workers would share cores and every CPU time would be inflated")
    if backend == "slurm":
        executors.require_slurm(args.dry_run)
    cores = _threads(None)
    threads = args.threads or max(1, cores // jobs) if backend == "local" else (
        args.threads or int(settings.get("threads", 1)))
    done = set() if args.force else results.completed_run_ids(out)
    pending = [c for c in executors.cells(specs)
               if not all(s.run_id() in done for s in c)]
    tasks = [executors.task(registry, c, out, threads, timeout,
                            threads * jobs if backend == "local" else threads) for c in pending]
    if not args.quiet:
        print(f"{len(pending)} of {len(executors.cells(specs))} cell(s) to run "
              f"({backend}: {jobs if backend == 'local' else 'one array task each'}"
              f"{' worker(s)' if backend == 'local' else ''}, {threads} thread(s) each)")
    if not tasks:
        return 0
    if backend == "slurm":
        config = executors.load_parallel_config(args.parallel_config)
        if args.dry_run:
            print(executors.sbatch_script(registry, tasks, config, threads,
                                          out.resolve() / "slurm"))
            return 0
    _writable(out)
    for shard in sorted((out / results.SHARDS).glob("*/")):  # damaged shards: before any work
        results.check_tables(shard)
    signals.install()
    order = _record_invocation(out, [s for c in pending for s in c], threads, baseline,
                               executor=backend, jobs=jobs)
    for t in tasks:
        t["invocation_order"] = order
    (out / results.SHARDS).mkdir(parents=True, exist_ok=True)
    try:
        if backend == "local":
            crashed = prime_cache([s for c in pending for s in c], registry.plugins_dirs,
                                  timeout=timeout)  # once, for all
            tasks = executors.without_crashed(registry, tasks, crashed, out)
            executors.run_local_workers(registry, tasks, out, jobs, args.quiet)
        else:
            submitted = executors.submit(registry, tasks, out, config, threads)
            if not args.quiet:
                print(f"submitted job array {submitted[0].job_id.split('_')[0]} "
                      f"({len(submitted)} task(s)); Ctrl-C detaches, --status re-attaches")
            executors.wait(registry, submitted, tasks, out, args.quiet)
    except KeyboardInterrupt:
        print(f"shiftbench: interrupted ({signals.signal_name()}); completed cells are kept in {out}"
              + ("; submitted jobs keep running (--status to follow them)"
                 if backend == "slurm" else ""), file=sys.stderr)
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(signals.exit_code())
    return len(tasks)


def _cmd_collect(args, registry) -> int:
    out = Path(args.results)
    if not (out / results.SHARDS).exists():
        raise UsageError(f"'{out}' has no {results.SHARDS}/ folder (nothing to collect)")
    results.check_tables(out)
    n = results.collect(out)
    print(f"{n} run(s) merged into {out}/")
    return 0


#: the longest time limit a run may be given [s] (a year; the interval timer overflows far above)
MAX_TIMEOUT = 3.2e7


def _check_timeout(timeout) -> None:
    if timeout is not None and not (0 < timeout <= MAX_TIMEOUT):
        raise UsageError(f"--timeout must be a number of seconds > 0 and at most {MAX_TIMEOUT:g} "
                         f"(a year), got {timeout:g}")


def _output(text: str) -> Path:
    if not text.strip():
        raise UsageError("--output must name a folder, got an empty string")
    return Path(text)


def _execute(registry, specs, threads: int, out: Path, quiet: bool, skip_done: bool = False,
             baseline: str | None = None, timeout: float | None = None) -> int:
    """Run specs into the tables in out; returns the number of runs done (skipped ones excluded).

    Ctrl-C, SIGTERM and SIGHUP end the invocation with exit code 130, 143, 129: the runs
    completed so far are kept, the interrupted one leaves nothing."""
    from shiftbench import executors
    _check_timeout(timeout)
    signals.install()
    _record_invocation(out, specs, threads, baseline)
    done_ids = results.completed_run_ids(out) if skip_done else set()
    if done_ids:  # a cell is kept whole or rerun whole: every ratio is taken inside one
        whole = [[s.run_id() for s in cell] for cell in executors.cells(specs)]
        done_ids = {i for ids in whole if all(i in done_ids for i in ids) for i in ids}
    try:
        done = executors.run_serial(registry, specs, threads, out, quiet, done_ids, timeout)
    except KeyboardInterrupt:
        print(f"shiftbench: interrupted ({signals.signal_name()}); completed runs are kept in "
              f"{out}", file=sys.stderr)
        sys.stdout.flush()
        sys.stderr.flush()
        # Every completed run is already on disk (written atomically). os._exit, not SystemExit:
        # in one CI run of three the process still died by SIGINT (exit -2) during interpreter
        # shutdown after this line; exiting here makes the code 130 (143, 129) every time.
        os._exit(signals.exit_code())
    return done



def _incomplete(registry, specs, out: Path) -> int:
    """Exit code of a run or suite: 0 if every requested run completed, else 1 with one line
    naming those that did not (a failed, diverged, timed-out or missing run)."""
    sm = results.read_summary(out)
    status = {} if sm is None else dict(zip(sm["run_id"], sm["status"].astype(str)))
    wanted = [s.run_id() for s in specs]
    bad = [(r, status.get(r, "missing")) for r in wanted if status.get(r) != "completed"]
    if not bad:
        return 0
    shown = ", ".join(f"{r} ({st})" for r, st in bad[:5]) + (" ..." if len(bad) > 5 else "")
    print(f"shiftbench: {len(bad)} of {len(wanted)} run(s) did not complete: {shown}",
          file=sys.stderr)
    return 1


#: NUMBA_THREADING_LAYER's values and the module each needs (numba.np.ufunc.<module>)
_LAYERS = {"tbb": "tbbpool", "omp": "omppool", "workqueue": "workqueue", "default": None,
           "safe": None, "threadsafe": None, "forksafe": None}


def _check_numba_environment() -> None:
    """numba's settings from the environment, checked before numba reads them (it fails
    deep inside the first parallel call otherwise, with a traceback)."""
    threads = os.environ.get("NUMBA_NUM_THREADS")
    if threads is not None:
        try:
            ok = int(threads) >= 1
        except ValueError:
            ok = False
        if not ok:
            raise UsageError(f"NUMBA_NUM_THREADS={threads!r} must be a whole number >= 1 (or "
                             "unset; --threads N chooses the threads of a run)")
    from shiftbench import kernel_choice
    if kernel_choice.problem():
        raise UsageError(kernel_choice.problem())
    layer = os.environ.get("NUMBA_THREADING_LAYER")
    if layer is not None:
        if layer not in _LAYERS:
            raise UsageError(f"NUMBA_THREADING_LAYER={layer!r} is not one of "
                             f"{', '.join(_LAYERS)}")
        if _LAYERS[layer]:
            import importlib
            try:
                importlib.import_module(f"numba.np.ufunc.{_LAYERS[layer]}")
            except ImportError as exc:
                raise UsageError(f"NUMBA_THREADING_LAYER={layer}: that threading layer is not "
                                 f"usable here ({str(exc).splitlines()[0][:80]}); install it "
                                 "(tbb: pip install tbb) or unset the variable") from None


def _check_counting(steps: int | None, registry=None, specs=()) -> None:
    if steps is None:
        return
    if steps < 1:
        raise UsageError(f"--count-instructions needs a number of steps >= 1, got {steps}")
    import math
    from shiftbench.limits import estimated_steps
    from shiftbench.spec import build_components
    for spec in {s.run_id(): s for s in specs}.values():
        case, solver, _ = build_components(registry, spec)
        planned = math.ceil(estimated_steps(case, solver))
        if steps > planned:
            raise UsageError(f"--count-instructions {steps} exceeds the {planned} steps of "
                             f"{spec.case} with {spec.shifter} at dx = {case.dx:g} (t_end = "
                             f"{case.t_end:g} s): count at most {planned}")
    from shiftbench import instructions
    try:
        instructions.valgrind()
    except instructions.Unavailable as exc:
        raise UsageError(str(exc)) from None


def _count_instructions(registry, specs, out: Path, steps: int | None, quiet: bool) -> None:
    """The instruction count of each configuration's first completed repetition, into its
    summary row (shiftbench.instructions); one already counted over as many steps is kept."""
    if steps is None:
        return
    from shiftbench import instructions
    sm = results.read_summary(out)
    rows = {} if sm is None else {r["run_id"]: r for r in sm.to_dict("records")}
    firsts = [(s, s.run_id()) for s in specs if s.repeat == 0]
    todo = [(s, i) for s, i in firsts if rows.get(i, {}).get("status") == "completed"
            and rows[i].get("instructions_steps") != steps]
    for k, (spec, run_id) in enumerate(todo):
        if not quiet:
            print(f"counting instructions [{k + 1}/{len(todo)}] {run_id}: {steps} steps "
                  "under valgrind", flush=True)
        try:
            counted = instructions.count(spec, steps, registry.plugins_dirs)
        except instructions.Unavailable as exc:
            _warn(f"{run_id}: no instruction count: {exc}")
            continue
        results.annotate_run(out, run_id, counted)
        if not quiet:
            print(f"    {counted['instructions_per_step']:.4g} instructions per step", flush=True)


def _cmd_run(args, registry) -> int:
    specs = _specs(args, registry)
    threads = _threads(args.threads)
    _check_timeout(args.timeout)
    _check_counting(args.count_instructions, registry, specs)
    out = _output(args.output)
    _writable(out)
    _execute(registry, specs, threads, out, args.quiet, baseline=args.baseline,
             timeout=args.timeout)
    _count_instructions(registry, specs, out, args.count_instructions, args.quiet)
    if not args.quiet:
        print(f"tables written to {out}/ ({results.TIMESERIES}, {results.SUMMARY}, {results.META})")
    if args.vtk:
        _vtk(out, out / "vtk", args.quiet)
    return _incomplete(registry, specs, out)


def _vtk(src: Path, out: Path, quiet: bool = False) -> int:
    from shiftbench.export import export_vtk
    series = export_vtk(src, out, note=lambda text: print(f"shiftbench: {text}", file=sys.stderr))
    if not quiet:
        print(f"{len(series)} VTK time series (.pvd) written to {out}/" if series else
              f"no particle snapshots in {src}/{results.SNAPSHOTS}: no VTK files written")
    return len(series)


def _cmd_export(args, registry) -> int:
    src = Path(args.results)
    if not (src / results.SNAPSHOTS).is_dir():
        raise UsageError(f"'{src}' holds no particle snapshots (no {results.SNAPSHOTS}/ folder)")
    out = _output(args.output) if args.output is not None else src / "vtk"
    _writable(out)
    _vtk(src, out)
    return 0


def _cmd_suite(args, registry) -> int:
    from shiftbench import suite as suites
    if (args.suite is None) == (args.config is None):
        raise UsageError("give a suite name (e.g. table2, all) or --config FILE, not both")
    _figure_options(args)
    args.suite = args.suite or args.config
    if args.repeat is not None and args.repeat < 1:
        raise UsageError(f"--repeat must be >= 1, got {args.repeat}")
    _reference(args)  # before any run, not after them
    shifters = registry.names("shifters") if args.all else args.shifter
    if shifters:
        _variants(shifters, registry)
    if args.suite == suites.ALL and args.config is None:
        name = suites.ALL
        specs, settings = suites.plan_all(registry, args.profile, shifters, args.repeat,
                                              args.allow_many)
    else:
        definition = suites.load(args.suite, registry)
        name = definition["name"]
        specs, settings = suites.plan(definition, registry, args.profile, shifters, args.repeat,
                                      args.allow_many)
    suites.check_size(specs, args.allow_many)
    threads = _threads(args.threads, int(settings.get("threads", 1)))
    baseline = args.baseline or settings.get("baseline")
    out = (_output(args.output) if args.output is not None
           else Path(f"shiftbench-results/{name}-{settings['profile'] or 'default'}"))
    title = f"suite {name}" + (f" ({settings['profile']})" if settings.get("profile") else "")
    timeout = args.timeout if args.timeout is not None else settings.get("timeout")
    timeout = None if timeout is None else float(timeout)
    _check_timeout(timeout)
    _check_counting(args.count_instructions, registry, specs)
    if args.status:
        from shiftbench import executors
        if not out.exists():
            raise UsageError(f"no results folder '{out}' (run the suite first)")
        counts = executors.status(registry, out, specs)
        print(f"suite {name}: cells {counts['done']} done, {counts['failed']} failed, "
              f"{counts['waiting']} not done (waiting, running or not submitted); "
              f"tables in {out}/")
        return 0
    backend = args.executor or settings.get("executor", "local")
    if args.dry_run and backend != "slurm":  # what would run here, how long: nothing runs
        _dry_run(registry, specs, out, title, force=args.force)
        return 0
    if args.jobs is not None or "jobs" in settings or backend == "slurm":  # else in-process
        cells = _execute_cells(registry, specs, args, settings, out, baseline, timeout)
        if args.dry_run:
            return 0
        if not args.quiet:
            print(f"{title}: {cells} cell(s) run; tables in {out}/")
    else:
        _writable(out)
        done = _execute(registry, specs, threads, out, args.quiet, skip_done=not args.force,
                        baseline=baseline, timeout=timeout)
        if not args.quiet:
            print(f"{title}: {done} run(s) done, "
                  f"{len(specs) - done} kept from before; tables in {out}/")
    if backend != "slurm":  # detached jobs: count once they are collected
        _count_instructions(registry, specs, out, args.count_instructions, args.quiet)
    if not args.no_report:
        from shiftbench import report
        where = report.build(out, out / "report", registry,
                             " ".join(["shiftbench", *sys.argv[1:]]), baseline, note=_warn,
                             pdf=args.pdf, ranking_reference=_reference(args),
                             figures=not args.no_figures)
        if not args.quiet:
            print(f"report written to {where}/")
    if args.vtk:
        _vtk(out, out / "vtk", args.quiet)
    if backend == "slurm" and not args.status:  # detached jobs may still be running
        return 0
    return _incomplete(registry, specs, out)


def _cmd_check_plugin(args, registry) -> int:
    from shiftbench.testing import run_case_checks, run_checks
    kind = next((k for k in ("shifters", "cases") if args.name in registry.entries[k]), None)
    if kind is None:  # the usual one-line error, naming both kinds' known names
        known = ", ".join(registry.names("shifters") + registry.names("cases")) or "none"
        why = next((f"; '{args.name}' is unavailable: {u.reason}" for u in registry.unavailable
                    if u.name == args.name), "")
        raise UsageError(f"unknown shifter or case '{args.name}' (known: {known}){why}")
    entry = registry.entries[kind][args.name]
    from shiftbench.priming import prime_cache
    prime_cache([], registry.plugins_dirs)  # the compiled-code self-check, before any kernel runs here
    print(f"conformance of {kind[:-1]} '{args.name}' [{entry.origin}]:")
    deprecations: list[str] = []
    with signals.no_process_exit():
        verdicts = (run_checks if kind == "shifters" else run_case_checks)(entry.cls, deprecations)
    for label, verdict, detail in verdicts:
        print(f"  {verdict:<5} {label:<26} {detail}")
    for text in deprecations:  # still working, but the author should move (CHANGELOG.md)
        print(f"  deprecated: {text}")
    failed = sum(v[1] in ("FAIL", "ERROR") for v in verdicts)
    skipped = sum(v[1] == "N/A" for v in verdicts)
    print(f"{len(verdicts) - failed - skipped} passed, {failed} failed, {skipped} not applicable")
    return 1 if failed else 0


def _cmd_cache(args, registry) -> int:
    from shiftbench import compiled
    if args.action == "clear":
        from filelock import Timeout
        try:
            freed = compiled.clear(note=lambda text: print(f"shiftbench: {text}; clearing "
                                                           "once it has finished",
                                                           file=sys.stderr, flush=True))
        except Timeout:
            raise UsageError(f"another process held the lock of numba's cache {compiled.root()} "
                             f"for {compiled.WRITE_WAIT:g} s: nothing was cleared") from None
        print(f"cleared numba's cache {compiled.root()} ({freed / 2**20:.1f} MiB); the next run "
              "compiles again")
        return 0
    info = compiled.info()
    print(f"folder:   {info['folder']}{'' if info['exists'] else ' (empty: nothing compiled yet)'}")
    print(f"size:     {info['bytes'] / 2**20:.1f} MiB in {info['entries']} compiled entries "
          f"(numba {info['numba']})")
    if info["foreign"]:
        print(f"other:    {info['foreign']} file(s) that are not numba's (`cache clear` keeps them)")
    last = info["last_check"]
    if not last:
        print("check:    never (it runs after each compile step of run, suite, check-plugin)")
    else:
        try:
            verdict = "passed" if last.get("ok") is True else "FAILED: " + "; ".join(
                f"{n}: {w}" for n, w in last.get("failed", []))
            line = (f"{last.get('when', '?')}: {last.get('checks', '?')} compiled families "
                    f"{verdict} in {float(last.get('seconds', 'nan')):.2f} s, fingerprint "
                    f"{last.get('fingerprint', '?')}")
        except (TypeError, ValueError):  # a record of another shape: say so, do not crash
            line = f"unreadable record {Path(info['folder']) / compiled.CHECK_NAME}"
        print(f"check:    {line}")
    return 0


def _warn(text: str) -> None:
    print(f"shiftbench: warning: {text}", file=sys.stderr)


def _dry_run(registry, specs, out: Path, title: str, force: bool = False) -> None:
    """Print each run the suite would make (what is already complete in ``out`` is kept
    unless --force), its particles, steps and a least time at suite.PARTICLE_STEPS_PER_S."""
    from shiftbench import suite
    from shiftbench.limits import estimated_steps
    done = set() if force or not (out / results.SUMMARY).exists() else \
        results.completed_run_ids(out)
    total, left = 0.0, 0
    for spec in specs:
        case = registry.get("cases", spec.case)(**spec.case_params)
        solver = registry.get("solvers", spec.solver)(**spec.solver_params)
        particles = case.estimated_particles() or 0
        steps = int(-(-estimated_steps(case, solver) // 1))  # whole steps
        seconds = particles * steps / suite.PARTICLE_STEPS_PER_S
        kept = spec.run_id(case.dx) in done
        if not kept:
            total += seconds
            left += 1
        print(f"  {spec.title()}: {particles} particles, {steps} steps, >= "
              f"{_duration(seconds)}{' (complete: kept)' if kept else ''}")
    print(f"{title} (dry run): {left} of {len(specs)} run(s) to make, >= {_duration(total)} at "
          f"{suite.PARTICLE_STEPS_PER_S / 1e6:g} M particle-steps/s on 2 cores, the first "
          f"compile aside; tables would go to {out}/; nothing was run")


def _duration(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 120 else (f"{seconds / 60:.0f} min" if seconds < 7200
                                                     else f"{seconds / 3600:.1f} h")


def _reference(args) -> Path | None:
    """--ranking-reference, checked: a readable scorecard.csv (case, headline, dx, label, rank)."""
    if getattr(args, "ranking_reference", None) is None:
        return None
    import pandas as pd
    path = Path(args.ranking_reference)
    try:
        head = pd.read_csv(path, nrows=1)
    except (OSError, ValueError) as exc:
        raise UsageError(f"--ranking-reference {path}: cannot be read as a CSV table "
                         f"({type(exc).__name__})") from None
    missing = [c for c in ("case", "headline", "dx", "label", "rank") if c not in head]
    if missing:
        raise UsageError(f"--ranking-reference {path} is not a scorecard.csv (no column "
                         f"{', '.join(missing)})")
    return path


def _figure_options(args) -> None:
    if args.pdf and args.no_figures:
        raise UsageError("--pdf writes figures and --no-figures none: give one of them")


def _cmd_report(args, registry) -> int:
    from shiftbench import report
    _figure_options(args)
    folders = [Path(f) for f in args.results]
    for src in folders:
        if not (src / results.SUMMARY).exists():  # every run failed before a sample
            raise UsageError(f"'{src}' holds no shiftbench tables (no {results.SUMMARY})")
        results.check_tables(src)
    if len(folders) > 1 and args.output is None:
        raise UsageError("a report of several results folders needs --output REPORTDIR")
    out = _output(args.output) if args.output is not None else folders[0] / "report"
    _writable(out)
    where = report.build(folders if len(folders) > 1 else folders[0], out, registry,
                         " ".join(["shiftbench", *sys.argv[1:]]),
                         args.baseline, note=_warn, particle_fields=args.particle_field,
                         embed_figures={"auto": None, "embed": True, "link": False}[args.html],
                         pdf=args.pdf, ranking_reference=_reference(args),
                         figures=not args.no_figures)
    print(f"report written to {where}/")
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv:  # a bare `shiftbench`: the usage, not an error line
        _parser().print_help()
        return EXIT_USAGE
    try:
        args = _parser().parse_args(argv)
        if args.allow_large:  # an environment variable, so that worker processes see it too
            os.environ[ALLOW_LARGE] = "1"
        _check_numba_environment()
        if args.command in ("run", "suite", "check-plugin", "cache") and compiled.root_problem():
            raise UsageError(compiled.root_problem())
        from shiftbench.provenance import INVOCATION_ENV
        import uuid
        os.environ[INVOCATION_ENV] = uuid.uuid4().hex[:12]  # this command's runs, and its workers'
        registry = load(args.plugins_dir, args.block)
        if args.command != "list":  # `list` shows them itself
            for u in registry.unavailable:
                if "already registered" in u.reason:
                    print(f"shiftbench: warning: plugin {u.name} [{u.origin}] refused: {u.reason}",
                          file=sys.stderr)
        commands = {"list": _cmd_list, "run": _cmd_run, "suite": _cmd_suite,
                    "check-plugin": _cmd_check_plugin, "report": _cmd_report,
                    "collect": _cmd_collect, "cache": _cmd_cache, "export": _cmd_export}
        return commands[args.command](args, registry)
    except (UsageError, ParameterError) as exc:
        print(f"shiftbench: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except compiled.CacheError as exc:
        print(f"shiftbench: error: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:
        import errno
        if exc.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG) or any(
                text in str(exc) for text in ("No space left", "File too large", "Disk quota")):
            print(f"shiftbench: error: the disk is full ({exc.strerror or str(exc).splitlines()[0]}"
                  f"{': ' + exc.filename if exc.filename else ''}); the tables keep the runs "
                  "written before", file=sys.stderr)
            return 1
        raise


def _writable_stream(stream) -> bool:
    """Whether a standard stream can be written: open, and its descriptor open for writing
    (a closed one is None, or its number reused by a file Python opened read-only)."""
    if stream is None:
        return False
    try:
        import fcntl
        mode = fcntl.fcntl(stream.fileno(), fcntl.F_GETFL) & os.O_ACCMODE
    except (OSError, ValueError, AttributeError, ImportError):
        return hasattr(stream, "write")  # not a descriptor (tests capture it): trust it
    return mode in (os.O_WRONLY, os.O_RDWR)


def entry() -> None:
    """The console script: main(), then exit at once. A thread a plugin left running must not
    keep a finished command alive (the interpreter would wait for it at shutdown)."""
    if not _writable_stream(sys.stderr):  # closed (2>&-): the command runs, messages go nowhere
        sys.stderr = open(os.devnull, "w")
    if not _writable_stream(sys.stdout):  # closed (>&-): nothing could be shown, say so
        print("shiftbench: error: standard output is closed; redirect it instead "
              "(> /dev/null, or --quiet)", file=sys.stderr)
        os._exit(EXIT_USAGE)
    try:
        code = main()
        sys.stdout.flush()
        sys.stderr.flush()
    except BrokenPipeError:  # output piped into a reader that stopped (`| head`): no traceback
        code = 0
    os._exit(code)


if __name__ == "__main__":
    entry()
