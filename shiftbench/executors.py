"""Where a suite's cells run: here, one after the other (the default); in N worker processes
on this machine (``--jobs N``); or as a SLURM job array through submitit (``--executor
slurm``). docs/usage.md, "Suites on many workers".

A **cell** is every method of one (case, parameter set, solver setting, repetition)
(:meth:`RunSpec.cell`): the unit that runs on one machine in one job, its methods interleaved,
so that each CPU ratio is measured on one machine. Each cell task writes its own results
folder, a *shard* (``OUT/shards/CELL/``); only the coordinator (or ``shiftbench collect``)
merges shards into the main tables, under their lock (:func:`results.collect`). A cell that
fails, is killed or times out gets ``failed`` rows with the reason; the next call runs it again,
whole (a cell is never half from one machine, half from another).

numba's cache: the coordinator compiles once in a child process before fanning out (as a
serial run does), so local workers load the same cached code and give bit-identical numbers.
SLURM tasks get a node-local ``NUMBA_CACHE_DIR`` (concurrent writes into one cache on NFS are
a known source of crashes) and warm it in a child process before their first run, so their
code is cached code too.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import time
from dataclasses import asdict
from pathlib import Path

from shiftbench import results
from shiftbench.api import ParameterError
from shiftbench.limits import estimated_steps
from shiftbench.priming import config_key, prime_cache
from shiftbench.provenance import INVOCATION_ENV, ORDER_ENV, invocation_id, invocation_order
from shiftbench.runner import execute
from shiftbench.spec import RunSpec

#: jobs.json in the output folder: the submitted SLURM jobs, for --status after a detach
JOBS = "jobs.json"
#: seconds per particle-step of one method on one core, measured: the no-op shifter on a
#: 31k-particle case, 26 ms per step on 2 threads (0.83 us per particle-step) -> 1.7 us on one
COST_PER_PARTICLE_STEP = 1.7e-6
#: the time limit's margin over that estimate: the costliest built-in shifters take up to
#: 2.7x the no-op one (docs/results.md, relative CPU), and machines differ
TIME_SAFETY = 4.0
#: sbatch options of a parallel config, as submitit names them (with the slurm_ prefix)
SLURM_KEYS = {"partition", "time", "cpus_per_task", "array_parallelism", "account", "qos",
              "mem", "constraint", "additional_parameters", "setup"}


class ExecutorError(ParameterError):
    """A backend that cannot run here (no sbatch, no submitit): a one-line message."""


def cells(specs: list[RunSpec]) -> list[list[RunSpec]]:
    """The specs grouped into cells, in the order their first run appears."""
    groups: dict[str, list[RunSpec]] = {}
    for spec in specs:
        groups.setdefault(spec.cell(), []).append(spec)
    return list(groups.values())



def task(registry, cell: list[RunSpec], out: Path, threads: int, timeout: float | None,
         cores_in_use: int) -> dict:
    """A cell as a JSON-able task for a worker process or a SLURM array task."""
    return {"cell": cell[0].cell(), "specs": [asdict(s) for s in cell],
            "run_ids": [s.run_id() for s in cell],
            "shard": str(Path(out).resolve() / results.SHARDS / cell[0].cell()),
            "threads": threads, "timeout": timeout, "cores_in_use": cores_in_use,
            "invocation": invocation_id(),
            "plugins_dirs": [str(d) for d in registry.plugins_dirs]}


def run_cell(task: dict, prime: bool = False) -> dict:
    """Run one cell into its shard (in a worker process or a SLURM task); returns
    {run_id: status}. ``prime``: compile into numba's cache in a child process first."""
    from shiftbench.registry import load
    if task.get("invocation"):  # the coordinator's: its rows and ours belong together
        os.environ[INVOCATION_ENV] = task["invocation"]
    if task.get("invocation_order"):  # and its place in the folder's order
        os.environ[ORDER_ENV] = str(task["invocation_order"])
    registry = load(task["plugins_dirs"])
    specs = [RunSpec(**s) for s in task["specs"]]
    crashed = prime_cache(specs, registry.plugins_dirs, timeout=task["timeout"]) if prime else {}
    shard = Path(task["shard"])
    shard.mkdir(parents=True, exist_ok=True)
    statuses = {}
    for spec in specs:
        if config_key(spec) in crashed:
            summary = failed_summary(registry, spec, crashed[config_key(spec)])
            results.append_run(shard, [], summary)
            statuses[summary["run_id"]] = "failed"
            continue
        def report(text, spec=spec):
            print(f"[{task['cell']}] {spec.shifter}: {text}", file=sys.stderr, flush=True)
        rows, summary, snapshots = execute(registry, spec, task["threads"],
                                           timeout=task["timeout"], report=report,
                                           cores_in_use=task["cores_in_use"])
        results.append_run(shard, rows, summary, snapshots)
        statuses[summary["run_id"]] = summary["status"]
    return statuses


def record_failed(registry, out: Path, task: dict, reason: str) -> int:
    """Failed summary rows (no time series) for the cell's runs that this invocation has not
    written to the main tables; returns how many."""
    sm = results.read_summary(out)
    written = results.completed_run_ids(out) | (set() if sm is None or "invocation" not in
                                                 sm.columns else set(
        sm.loc[sm["invocation"] == invocation_id(), "run_id"]))
    n = 0
    for spec_d, run_id in zip(task["specs"], task["run_ids"]):
        if run_id in written:
            continue
        results.append_run(out, [], failed_summary(registry, RunSpec(**spec_d), reason))
        n += 1
    return n


def failed_summary(registry, spec: RunSpec, reason: str) -> dict:
    """The summary row of a run that failed before it could start."""
    return {"run_id": spec.run_id(), "case": spec.case, "shifter": spec.shifter,
            "label": spec.shifter, "solver": spec.solver, "dx": spec.dx(registry),
            "repeat": spec.repeat, "status": "failed", "reason": reason[:500],
            "n_particles": 0, "n_steps": 0, "cell": spec.cell(),
            "plugins_loaded": registry.loaded(),
            "invocation": invocation_id(), "invocation_order": invocation_order(),
            "finished_at": time.time()}


def without_crashed(registry, tasks: list[dict], crashed: dict[str, str], out: Path) -> list[dict]:
    """The tasks without the runs whose configuration crashed the priming child (priming's
    {config_key: why}); those runs get a failed row in ``out``, never a process to crash."""
    if not crashed:
        return tasks
    kept = []
    for t in tasks:
        pairs = [(d, rid) for d, rid in zip(t["specs"], t["run_ids"])
                 if config_key(RunSpec(**d)) not in crashed]
        for d in t["specs"]:
            spec = RunSpec(**d)
            if config_key(spec) in crashed:
                results.append_run(out, [], failed_summary(registry, spec,
                                                           crashed[config_key(spec)]))
        if pairs:
            kept.append({**t, "specs": [d for d, _ in pairs], "run_ids": [r for _, r in pairs]})
    return kept


def _fresh_shard(task: dict) -> None:
    """A cell runs whole: what an earlier attempt left in its shard goes."""
    shutil.rmtree(task["shard"], ignore_errors=True)


class CellProgress:
    """Cells done / running / failed as a tqdm bar in a terminal, else a line per change."""

    def __init__(self, total: int, quiet: bool) -> None:
        from tqdm import tqdm
        self.total, self.quiet = total, quiet
        self.done = self.failed = self.running = 0
        self.bar = tqdm(total=total, desc="cells", unit="cell", leave=False) \
            if not quiet and sys.stderr.isatty() else None

    def update(self, running: int, finished: int = 0, failed: int = 0) -> None:
        """``finished`` cells ended without a failure, ``failed`` ones with one."""
        self.running, self.done, self.failed = running, self.done + finished, self.failed + failed
        text = f"{self.done} done, {self.running} running, {self.failed} failed of {self.total}"
        if self.bar is not None:
            self.bar.update(finished + failed)
            self.bar.set_postfix_str(text)
        elif not self.quiet and (finished or failed):
            print(f"cells: {text}", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def run_serial(registry, specs: list[RunSpec], threads: int, out: Path, quiet: bool,
               done_ids: set, timeout: float | None) -> int:
    """The serial executor: every spec here, one after the other, each run appended to the
    tables in ``out`` as it completes (those in ``done_ids`` kept); the cache primed once
    first. Returns the number of runs done. The caller (the CLI) owns Ctrl-C and the record
    of the invocation, as for the worker and SLURM executors."""
    from shiftbench.report import run_line
    progress = not quiet and sys.stderr.isatty()
    done = 0
    crashed = prime_cache([s for s in specs if s.run_id() not in done_ids],
                          registry.plugins_dirs, timeout=timeout)
    for k, spec in enumerate(specs):
        if spec.run_id() in done_ids:
            if not quiet:
                print(f"[{k + 1}/{len(specs)}] {spec.title()}: already "
                      "complete, kept")
            continue
        if config_key(spec) in crashed:  # it would crash this process too
            results.append_run(out, [], failed_summary(registry, spec, crashed[config_key(spec)]))
            done += 1
            if not quiet:
                print(f"[{k + 1}/{len(specs)}] {spec.title()}: failed: "
                      f"{crashed[config_key(spec)]}", flush=True)
            continue

        def report(text, k=k, spec=spec):
            line = f"[{k + 1}/{len(specs)}] {spec.title()}: {text}"
            if progress:
                from tqdm import tqdm
                tqdm.write(line, file=sys.stderr)
            else:
                print(line, file=sys.stderr, flush=True)
        rows, summary, snapshots = execute(registry, spec, threads, progress=progress,
                                           timeout=timeout, report=None if quiet else report)
        results.append_run(out, rows, summary, snapshots)
        done += 1
        if not quiet:
            print(f"[{k + 1}/{len(specs)}] "
                  + run_line(registry.get("cases", spec.case), rows, summary), flush=True)
    return done


def run_local_workers(registry, tasks: list[dict], out: Path, jobs: int,
                      quiet: bool = False) -> int:
    """Run the tasks in ``jobs`` worker processes at a time (``python -m
    shiftbench.executors TASK``, each with its own numba threads); a worker that dies fails
    its cell only. Returns the number of cells that completed without a failure."""
    logs = Path(out) / results.SHARDS
    queue, running, ok = list(tasks), {}, 0
    progress = CellProgress(len(tasks), quiet)
    try:
        while queue or running:
            while queue and len(running) < jobs:
                t = queue.pop(0)
                _fresh_shard(t)
                Path(t["shard"]).mkdir(parents=True)
                path = Path(t["shard"]) / "task.json"
                path.write_text(json.dumps(t))
                log = open(logs / f"{t['cell']}.log", "w")
                env = {**os.environ, "NUMBA_NUM_THREADS": str(t["threads"])}
                running[subprocess.Popen([sys.executable, "-m", "shiftbench.executors",
                                          str(path)], stdout=log, stderr=log, env=env)] = (t, log)
                progress.update(len(running))
            time.sleep(0.2)
            for proc, (t, log) in list(running.items()):
                code = proc.poll()
                if code is None:
                    continue
                del running[proc]
                log.close()
                results.collect(out)
                # a worker that ended (even with code 0: a plugin's os._exit) before writing
                # a run leaves that run as a failed row, never a gap
                record_failed(registry, out, t, _exit_reason(code))
                failed = _failed_in_main(out, t)
                ok += not failed
                progress.update(len(running), finished=int(not failed), failed=int(bool(failed)))
    except BaseException:  # Ctrl-C or an error here: no worker outlives the coordinator
        for proc in running:
            proc.terminate()
        for proc in running:
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
        try:
            results.collect(out)
        except results.DamagedTable:
            pass
        raise
    finally:
        progress.close()
    return ok


def _exit_reason(code: int) -> str:
    if code < 0:
        return f"worker killed by signal {-code} (cell to be run again)"
    if code == 0:
        return ("the worker process ended before it wrote this run (a plugin ending the "
                "process?); its log: shards/<cell>.log")
    return f"worker exited with code {code} (its log: shards/<cell>.log)"


def _failed_in_main(out: Path, task: dict) -> int:
    done = results.completed_run_ids(out)
    return sum(rid not in done for rid in task["run_ids"])


# ----------------------------------------------------------------------------- SLURM

def load_parallel_config(path: str | None) -> dict:
    """The [slurm] table of a TOML parallel config; unknown keys are an error."""
    if path is None:
        return {}
    try:
        import tomllib
    except ModuleNotFoundError:  # Python < 3.11
        import tomli as tomllib
    try:
        data = tomllib.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ParameterError(f"--parallel-config {path}: {exc}") from None
    slurm = data.get("slurm", {})
    if not isinstance(slurm, dict):
        raise ParameterError(f"--parallel-config {path}: [slurm] must be a table, got "
                             f"{type(slurm).__name__}")
    unknown = sorted(set(slurm) - SLURM_KEYS)
    if unknown or set(data) - {"slurm"}:
        raise ParameterError(f"--parallel-config {path}: unknown key(s) "
                             f"{', '.join(unknown or sorted(set(data) - {'slurm'}))} "
                             f"(known: [slurm] {', '.join(sorted(SLURM_KEYS))})")
    for key, value in slurm.items():
        _check_slurm_value(path, key, value)
    return slurm


#: [slurm] keys that are whole numbers >= 1 (minutes, cores, array tasks at once)
SLURM_COUNTS = ("time", "cpus_per_task", "array_parallelism")


def _check_slurm_value(path, key, value) -> None:
    """One [slurm] value: counts are integers >= 1, setup a list of lines, every other value
    one line of text (a newline would add lines to the job script)."""
    where = f"--parallel-config {path}: [slurm] {key}"
    if key in SLURM_COUNTS:
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ParameterError(f"{where} must be a whole number >= 1, got {value!r}")
    elif key == "setup":
        if not (isinstance(value, list) and all(isinstance(v, str) for v in value)):
            raise ParameterError(f"{where} must be a list of shell lines, got {value!r}")
    elif key == "additional_parameters":
        if not isinstance(value, dict) or any("\n" in f"{k}{v}" or "\r" in f"{k}{v}"
                                               for k, v in value.items()):
            raise ParameterError(f"{where} must be a table of one-line values")
    elif not isinstance(value, str) or "\n" in value or "\r" in value:
        raise ParameterError(f"{where} must be one line of text, got {value!r}")


def estimated_minutes(registry, task: dict) -> int:
    """A time limit for one cell [min]: particles x steps x COST_PER_PARTICLE_STEP per method,
    over the task's threads, times TIME_SAFETY; at least 10 min."""
    seconds = 0.0
    for s in task["specs"]:
        case = registry.get("cases", s["case"])(**s["case_params"])
        seconds += (case.estimated_particles() or 0) * estimated_steps(case)
    seconds *= COST_PER_PARTICLE_STEP / max(task["threads"], 1) * TIME_SAFETY
    return max(10, math.ceil(seconds / 60.0))


def slurm_parameters(registry, tasks: list[dict], config: dict, threads: int) -> dict:
    """submitit's update_parameters() arguments for the job array: the config's values,
    else cpus_per_task = threads, the time limit from the largest cell, and a node-local
    numba cache."""
    time_min = config.get("time") or max(estimated_minutes(registry, t) for t in tasks)
    setup = ['export NUMBA_CACHE_DIR="${TMPDIR:-/tmp}/shiftbench-numba-${SLURM_JOB_ID}"',
             *config.get("setup", [])]
    params = {"timeout_min": int(time_min), "slurm_cpus_per_task": int(config.get("cpus_per_task", threads)),
              "slurm_array_parallelism": int(config.get("array_parallelism", 256)),
              "slurm_setup": setup, "name": "shiftbench"}
    for key in ("partition", "account", "qos", "mem", "constraint", "additional_parameters"):
        if key in config:
            params[f"slurm_{key}"] = config[key]
    return params


def sbatch_script(registry, tasks: list[dict], config: dict, threads: int, folder: Path) -> str:
    """The job-array script submitit would submit (for --dry-run and the tests)."""
    from submitit.slurm import slurm
    p = slurm_parameters(registry, tasks, config, threads)
    return slurm._make_sbatch_string(
        command="python -u -m submitit.core._submit <folder>", folder=folder, job_name=p["name"],
        time=p["timeout_min"], cpus_per_task=p["slurm_cpus_per_task"],
        array_parallelism=p["slurm_array_parallelism"], map_count=len(tasks),
        setup=p["slurm_setup"], **{k[len("slurm_"):]: v for k, v in p.items() if k in (
            "slurm_partition", "slurm_account", "slurm_qos", "slurm_mem", "slurm_constraint",
            "slurm_additional_parameters")})


def require_slurm(dry_run: bool = False) -> None:
    try:
        import submitit  # noqa: F401
    except ModuleNotFoundError:
        raise ExecutorError("--executor slurm needs the submitit package: "
                            "pip install 'shiftbench[slurm]'") from None
    if not dry_run and shutil.which("sbatch") is None:
        raise ExecutorError("--executor slurm needs SLURM (no sbatch on PATH on this machine); "
                            "use --jobs N for local workers or --dry-run to see the job array")


def submit(registry, tasks: list[dict], out: Path, config: dict, threads: int, executor=None):
    """Submit the tasks as one job array (submitit); record the jobs in OUT/jobs.json.
    ``executor``: a submitit executor to use instead (the tests pass a local one)."""
    import submitit
    folder = Path(out).resolve() / "slurm"
    if executor is None:
        executor = submitit.AutoExecutor(folder=folder, cluster="slurm")
        executor.update_parameters(**slurm_parameters(registry, tasks, config, threads))
    for t in tasks:
        _fresh_shard(t)
    jobs = executor.map_array(run_cell, tasks, [True] * len(tasks))
    entries = [{"cell": t["cell"], "job_id": str(j.job_id), "task": t} for t, j in zip(tasks, jobs)]
    results.write_json(Path(out) / JOBS, {"folder": str(folder), "jobs": entries})
    return jobs


def wait(registry, jobs, tasks: list[dict], out: Path, quiet: bool = False,
         poll: float = 5.0) -> int:
    """Follow submitted jobs until they end, merging each cell's shard as it finishes and
    recording a failed, timed-out or pre-empted task with submitit's reason. Ctrl-C detaches
    (the jobs keep running; ``--status`` re-attaches). Returns cells completed without a
    failure."""
    pending = dict(zip(range(len(jobs)), zip(jobs, tasks)))
    progress = CellProgress(len(jobs), quiet)
    ok = 0
    try:
        while pending:
            finished = [k for k, (job, _) in pending.items() if job.done()]
            for k in finished:
                job, t = pending.pop(k)
                results.collect(out)
                try:
                    exc = job.exception()
                except Exception as err:  # submitit: the job ended without a result
                    exc = err
                text = str(exc).strip().splitlines() if exc else []
                failed = record_failed(registry, out, t, f"job {job.job_id}: "
                                       + (text[-1] if text else type(exc).__name__)) if exc else 0
                failed += _failed_in_main(out, t)
                ok += not failed
                progress.update(len(pending), finished=int(not failed), failed=int(bool(failed)))
            if pending:
                progress.update(len(pending))
                time.sleep(poll)
    finally:
        progress.close()
    return ok


def status(registry, out: Path, specs: list[RunSpec]) -> dict:
    """This suite's cells (from its specs) done / failed / not done yet (waiting, running or
    not submitted), after merging what the shards hold."""
    out = Path(out)
    results.collect(out)
    done = results.completed_run_ids(out)
    sm = results.read_summary(out)
    failed_ids = set(sm.loc[sm["status"] != "completed", "run_id"]) if sm is not None else set()
    counts = {"done": 0, "failed": 0, "waiting": 0}
    for cell in cells(specs):
        ids = [s.run_id() for s in cell]
        key = ("done" if all(i in done for i in ids) else
               "failed" if any(i in failed_ids for i in ids) else "waiting")
        counts[key] += 1
    return counts


if __name__ == "__main__":  # a local worker: python -m shiftbench.executors TASK.json
    run_cell(json.loads(Path(sys.argv[1]).read_text()))
