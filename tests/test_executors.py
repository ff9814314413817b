"""Suites on many workers (shiftbench.executors): cells, local worker processes, shards that
are merged idempotently, a killed worker, the SLURM job array (generated, and run end to end
through submitit's local executor), and the benchmark-hygiene columns."""
import os
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from shiftbench import executors, results, suite
from shiftbench.machine import hygiene
from shiftbench.report import CaseReport, relative_cpu_table

import command

TWO_CELLS = """
name = "two_cells"
case = "oscillating_droplet"
shifters = ["no_shifting", "delta_plus", "lniips"]
repeat = 1
threads = 1
default_profile = "tiny"
[profiles.tiny]
case = { dx = [0.1, 0.08], t_end = 0.3 }
"""


def shiftbench(*args, env=None):
    return command.shiftbench(*args, timeout=600, env={**os.environ, **(env or {})})


@pytest.fixture
def two_cells(tmp_path):
    path = tmp_path / "two_cells.toml"
    path.write_text(TWO_CELLS)
    return path


def test_a_cell_is_every_method_of_one_parameter_set_and_repetition(registry):
    specs, _ = suite.plan(suite.load("table2", registry), registry, "quick")
    cells = executors.cells(specs)
    assert len(cells) == 2  # dx 0.05, two repetitions
    every = suite.every_shifter({"case": "oscillating_droplet", "shifters": ["*"]}, registry)
    assert set(every) == set(registry.names("shifters"))  # the open drop takes every method
    for cell in cells:
        # every registered method, and three lniips variants
        assert [s.shifter for s in cell] == every + ["lniips", "lniips", "lniips"]
        assert len({(s.repeat, s.case_params["dx"]) for s in cell}) == 1
    assert [c[0].repeat for c in cells] == [0, 1]


def _accuracy(out):
    ts, sm, _ = results.load(out)
    drop = [c for c in ts.columns if c in ("attempt",)]
    ts = ts.drop(columns=drop).sort_values(["run_id", "t"]).reset_index(drop=True)
    numeric = [c for c in ts.columns if pd.api.types.is_float_dtype(ts[c])
               and c not in results_timing_columns(ts)]
    return ts[["run_id", "t", *numeric]], sm


def results_timing_columns(ts):
    return {c for c in ts.columns if c.endswith("_s") or "wall" in c or "cpu" in c}


def test_two_workers_give_the_serial_numbers_bit_for_bit(two_cells, tmp_path):
    serial, parallel = tmp_path / "serial", tmp_path / "parallel"
    first = shiftbench("suite", "--config", str(two_cells), "--output", str(serial), "--quiet",
                       "--no-report", "--threads", "1")
    assert first.returncode == 0, first.stderr
    second = shiftbench("suite", "--config", str(two_cells), "--output", str(parallel),
                        "--quiet", "--no-report", "--jobs", "2", "--threads", "1")
    assert second.returncode == 0, second.stderr
    a, sm_a = _accuracy(serial)
    b, sm_b = _accuracy(parallel)
    assert len(sm_b) == 6 and (sm_b.status == "completed").all()
    assert set(sm_b.cell) == set(sm_a.cell) and sm_b.cell.nunique() == 2
    pd.testing.assert_frame_equal(a, b, check_exact=True)
    # the shards merged once: collecting again copies nothing
    assert results.collect(parallel) == 0
    again = shiftbench("collect", str(parallel))
    assert again.returncode == 0 and "0 run(s) merged" in again.stdout


def _workers(pid):
    """pids of the coordinator's worker processes (python -m shiftbench.executors)."""
    found = []
    try:
        children = open(f"/proc/{pid}/task/{pid}/children").read().split()
    except OSError:
        return found
    for child in children:
        try:
            if b"shiftbench.executors" in open(f"/proc/{child}/cmdline", "rb").read():
                found.append(int(child))
        except OSError:
            pass
    return found


def test_a_killed_worker_fails_its_cell_and_the_next_call_runs_it(two_cells, tmp_path):
    import signal
    import time
    longer = tmp_path / "longer.toml"
    longer.write_text(TWO_CELLS.replace("t_end = 0.3", "t_end = 3.0"))
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "shiftbench.cli", "suite", "--config",
                             str(longer), "--output", str(out), "--no-report",
                             "--jobs", "2"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    deadline = time.time() + 300
    while not _workers(proc.pid) and time.time() < deadline:
        time.sleep(0.1)
    # mid-cell: once a shard holds its first run (a fixed sleep was late on a fast machine)
    while not list((out / results.SHARDS).glob("*/summary.parquet")) and time.time() < deadline:
        time.sleep(0.05)
    victim = _workers(proc.pid)[0]
    os.kill(victim, signal.SIGKILL)
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 1, err  # a requested run did not complete
    assert "did not complete" in err.splitlines()[-1]
    assert "cells: 1 done, 0 running, 1 failed of 2" in err  # the killed cell is not "done"
    ts, sm, _ = results.load(out)  # readable
    failed = sm[sm.status == "failed"]
    assert len(failed) >= 1 and failed.reason.str.contains("killed by signal 9").all()
    assert failed.cell.nunique() == 1  # the other cell is whole
    rerun = shiftbench("suite", "--config", str(longer), "--output", str(out), "--quiet",
                       "--no-report", "--jobs", "2")
    assert rerun.returncode == 0, rerun.stderr
    _, sm, _ = results.load(out)
    assert len(sm) == 6 and (sm.status == "completed").all()


def test_the_job_array_script(registry, two_cells, tmp_path):
    specs, _ = suite.plan(suite.load(str(two_cells), registry), registry)
    tasks = [executors.task(registry, c, tmp_path, 2, None, 2) for c in executors.cells(specs)]
    config = {"partition": "short", "account": "sph", "array_parallelism": 1,
              "additional_parameters": {"mail_type": "END"}}
    text = executors.sbatch_script(registry, tasks, config, 2, tmp_path / "slurm")
    for line in ("#SBATCH --array=0-1%1", "#SBATCH --partition=short", "#SBATCH --account=sph",
                 "#SBATCH --cpus-per-task=2", "#SBATCH --time=10", "#SBATCH --mail-type=END",
                 "export NUMBA_CACHE_DIR="):
        assert line in text, (line, text)
    # the time limit follows the cell's size: 100x the particle-steps is far above 10 min
    big = {**tasks[0], "specs": [{**s, "case_params": {"dx": 0.01, "t_end": 20.0}}
                                 for s in tasks[0]["specs"]]}
    assert executors.estimated_minutes(registry, big) > 60


def test_a_cell_runs_through_submitit_end_to_end(registry, two_cells, tmp_path):
    submitit = pytest.importorskip("submitit")
    specs, _ = suite.plan(suite.load(str(two_cells), registry), registry)
    cells = executors.cells(specs)[:1]
    out = tmp_path / "out"
    out.mkdir()
    tasks = [executors.task(registry, c, out, 1, None, 1) for c in cells]
    local = submitit.AutoExecutor(folder=out / "slurm", cluster="local")
    local.update_parameters(timeout_min=10)
    jobs = executors.submit(registry, tasks, out, {}, 1, executor=local)
    assert executors.wait(registry, jobs, tasks, out, quiet=True, poll=0.5) == 1
    _, sm, _ = results.load(out)
    assert len(sm) == 3 and (sm.status == "completed").all()
    # counted over the suite's own cells: the second was never submitted
    assert executors.status(registry, out, specs) == {"done": 1, "failed": 0, "waiting": 1}


def test_slurm_without_slurm_is_one_line(two_cells, tmp_path):
    if executors.shutil.which("sbatch"):
        pytest.skip("this machine has SLURM")
    res = shiftbench("suite", "--config", str(two_cells), "--output", str(tmp_path / "o"),
                     "--executor", "slurm")
    assert res.returncode == 2
    assert res.stderr.count("\n") == 1 and "sbatch" in res.stderr and "Traceback" not in res.stderr
    dry = shiftbench("suite", "--config", str(two_cells), "--output", str(tmp_path / "o"),
                     "--executor", "slurm", "--dry-run")
    assert dry.returncode == 0 and "#SBATCH --array=0-1" in dry.stdout


def test_a_busy_machine_is_marked_and_ratios_stay_inside_cells():
    quiet = {"load": 0.3, "governor": "performance", "affinity": 2}
    busy = {**quiet, "load": 3.9}
    assert not hygiene(quiet, {**quiet, "load": 2.1}, 2)["machine_busy"]
    assert hygiene(quiet, busy, 2)["machine_busy"]
    # two cells on two hosts: each ratio inside its cell; a third run whose baseline ran on
    # another host gives no ratio
    rows = []
    for cell, host, base, meth, busy in (("c0", "a", 100.0, 110.0, False),
                                         ("c1", "b", 50.0, 65.0, True)):
        rows += [{"label": "none", "cell": cell, "host": host, "cpu_s": base},
                 {"label": "m", "cell": cell, "host": host, "cpu_s": meth, "machine_busy": busy}]
    rows.append({"label": "m", "cell": "c1", "host": "c", "cpu_s": 1.0, "machine_busy": True})
    sm = pd.DataFrame(rows).assign(status="completed", dx=0.1, repeat=0, wall_s=1.0,
                                   shift_wall_s=0.0, compile_s=0.0, n_particles=10, n_steps=1,
                                   threads=1)
    sm["machine_busy"] = sm["machine_busy"].fillna(False)
    cr = CaseReport("x", None, pd.DataFrame(), sm, None, None, baseline="none")
    rel = relative_cpu_table(cr).set_index("label")
    assert rel.loc["m", "repeats"] == 2
    assert rel.loc["m", "relative_cpu_min"] == pytest.approx(1.1)
    assert rel.loc["m", "relative_cpu_max"] == pytest.approx(1.3)
    assert rel.loc["m", "spread_warning"]  # 1.1 to 1.3: more than 10 % of the median
    assert rel.loc["m", "busy_runs"] == 1  # the host-c run has no ratio, so it is not counted
    assert not rel.loc["none", "spread_warning"]
    assert np.isfinite(rel.loc["m", "relative_cpu"])


def test_every_run_records_the_machine_and_its_memory(registry):
    """The summary carries the cell, host, load average, governor, affinity, busy flag and
    the run's own peak memory per particle (positive, and below the size check's generous
    estimate per particle)."""
    from shiftbench.limits import BYTES_PER_PARTICLE
    from shiftbench.runner import execute
    from shiftbench.spec import RunSpec
    spec = RunSpec("oscillating_droplet", "lniips", case_params={"dx": 0.025, "t_end": 0.05})
    # the second run of the process: the first may start what a process starts once (the
    # threading layer, numba's runtime), a few MB that no particle count explains (seen with
    # pytest-xdist, where this test can be a worker's first run: 2,087 B per particle)
    execute(registry, spec, 1)
    _, summary, _ = execute(registry, spec, 1)
    assert summary["cell"] == spec.cell() and summary["host"]
    for key in ("load_start", "load_end", "cpu_affinity", "cores_in_use"):
        assert summary[key] >= 0, key
    assert isinstance(summary["machine_busy"], bool) and summary["cpu_governor"]
    assert summary["peak_rss_bytes"] >= summary["rss_before_run_bytes"] > 0
    assert 0 < summary["run_memory_per_particle_bytes"] < BYTES_PER_PARTICLE


def test_a_dry_run_says_what_would_run_and_runs_nothing(tmp_path):
    """--dry-run without SLURM (in-process and with --jobs): each run with its particles,
    steps and a least time, the total, and no results folder."""
    for extra in ([], ["--jobs", "2"]):
        out = command.shiftbench("suite", "taylor_green", "--profile", "smoke", "--dry-run",
                                 "--output", tmp_path / "o", *extra, timeout=120)
        assert out.returncode == 0, out.stderr
        lines = out.stdout.rstrip().splitlines()
        assert any(line.startswith("  taylor_green delta_plus dx 0.05 r0: 400 particles, 267 steps")
                   for line in lines), out.stdout
        assert "(dry run): " in lines[-1] and "nothing was run" in lines[-1]
        assert not (tmp_path / "o").exists()


def test_progress_counts_a_failed_cell_as_failed_not_done(capsys):
    progress = executors.CellProgress(3, quiet=False)  # stderr is no terminal here: lines
    progress.update(2)
    progress.update(1, finished=1)
    progress.update(0, failed=1)
    lines = capsys.readouterr().err.splitlines()
    assert lines == ["cells: 1 done, 1 running, 0 failed of 3",
                     "cells: 1 done, 0 running, 1 failed of 3"]
