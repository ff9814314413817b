"""The command line, run as a user would: exit codes, one-line errors, the tables."""
import json
import re
import subprocess

import pandas as pd
import pytest

from command import shiftbench

from shiftbench.registry import load
from shiftbench.simulation import sample_times

TIMESERIES_COLUMNS = (
    "run_id case shifter solver dx step t a_sph b_sph a_extent b_extent a_exact b_exact "
    "axis_error_a axis_error_b kinetic_energy potential_energy compressible_energy "
    "mechanical_energy_error total_mass area_error volume_error flagged_fraction "
    "max_shift_over_dx linf_h_gradc").split()
SUMMARY_COLUMNS = (
    "run_id case shifter solver dx n_particles n_steps t_end status wall_s cpu_s compile_s "
    "shift_wall_s particle_steps_per_s threads threading_layer omp_wait_policy git_sha "
    "version_numpy version_numba").split()



def test_list_shows_builtins_with_origin():
    out = shiftbench("list", "-v")
    assert out.returncode == 0
    assert re.search(r"no_shifting\s+\[built-in\]", out.stdout)
    assert re.search(r"oscillating_droplet\s+\[built-in\]", out.stdout)
    assert "cfl = 1.0 [-]" in out.stdout


@pytest.mark.parametrize("args,message", [
    (["run", "nocase", "--shifter", "no_shifting"],
     f"unknown case 'nocase' (known: {', '.join(load(autoload=False).names('cases'))})"),
    (["run", "oscillating_droplet", "--shifter", "magic"], "unknown shifter 'magic' (known: "),
    (["run", "oscillating_droplet", "--shifter", "no_shifting", "--dx", "-0.1"], "--dx must be > 0"),
    (["run", "oscillating_droplet", "--shifter", "no_shifting", "--dx", "0.5"], "too coarse"),
    (["run", "oscillating_droplet", "--shifter", "no_shifting", "--param", "solver.cfx=1"],
     "wcsph has no parameter 'cfx' (known: "),
    (["run", "oscillating_droplet", "--shifter", "no_shifting", "--param", "solver.cfl=fast"],
     "parameter 'wcsph.cfl' expects float"),
    (["run", "oscillating_droplet", "--shifter", "no_shifting", "--param", "solver.eos=ideal"],
     "must be one of linear, tait"),
    (["run", "oscillating_droplet", "--shifter", "no_shifting", "--param", "delta_plus.R=1"],
     "not case, solver or a shifter of this run"),
    (["run", "oscillating_droplet", "--shifter", "no_shifting", "--param", "cfl"],
     "component.parameter=value"),
    (["run", "oscillating_droplet"], "--shifter"),
    # a case with a physical viscosity sets alpha itself: the solver's alpha is not ignored
    (["run", "taylor_green", "--shifter", "no_shifting", "--param", "solver.alpha=0.1"],
     "wcsph.alpha has no effect on taylor_green: the case sets the kinematic viscosity nu"),
    # a case with an artificial viscosity of its own: that is the one to change
    (["run", "dam_break", "--shifter", "no_shifting", "--param", "solver.alpha=0.1"],
     "wcsph.alpha has no effect on dam_break: the case sets its own artificial viscosity "
     "alpha = 0.02; change it with --param case.alpha=VALUE"),
    (["run", "dam_break", "--shifter", "no_shifting", "--param", "solver.viscosity=morris"],
     "wcsph.viscosity=morris needs a case with a kinematic viscosity nu; dam_break has none"),
    (["frobnicate"], "invalid choice"),
    # a skin beyond the domain lists every pair: a configuration error, never a "diverged" run
    (["run", "oscillating_droplet", "--shifter", "no_shifting", "--param", "solver.skin=1e6"],
     "parameter 'wcsph.skin' must be <= 10; got 1000000.0"),
    (["run", "oscillating_droplet", "--shifter", "no_shifting", "--count-instructions", "0"],
     "--count-instructions needs a number of steps >= 1, got 0"),
    # dt = 0.01 s at dx 0.1: 0.05 s is 5 steps
    (["run", "oscillating_droplet", "--shifter", "no_shifting", "--dx", "0.1", "--t-end", "0.05",
      "--count-instructions", "400"], "--count-instructions 400 exceeds the 5 steps of "
     "oscillating_droplet with no_shifting at dx = 0.1"),
])
def test_bad_input_is_one_line_exit_2(args, message):
    out = shiftbench(*args)
    assert out.returncode == 2, out.stderr
    assert message in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and "Traceback" not in out.stderr


def test_unwritable_output(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    out = shiftbench("run", "oscillating_droplet", "--shifter", "no_shifting", "--dx", "0.1",
                     "--t-end", "0.01", "--output", str(blocker / "sub"))
    assert out.returncode == 2 and "cannot write to output folder" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1


def test_run_writes_tables(tmp_path):
    out = shiftbench("run", "oscillating_droplet", "--shifter", "no_shifting", "--dx", "0.1",
                     "--t-end", "0.3", "--sample-dt", "0.1", "--repeat", "2",
                     "--param", "solver.cfl=1.5", "--param", "case.A0=0.5",
                     "--output", str(tmp_path), "--quiet", "--threads", "1")
    assert out.returncode == 0, out.stderr
    ts = pd.read_parquet(tmp_path / "timeseries.parquet")
    sm = pd.read_parquet(tmp_path / "summary.parquet")
    meta = json.loads((tmp_path / "meta.json").read_text())
    assert set(TIMESERIES_COLUMNS) <= set(ts.columns)
    assert set(SUMMARY_COLUMNS) <= set(sm.columns)
    assert len(sm) == 2 and sm.run_id.nunique() == 2 and (sm.status == "completed").all()
    assert (sm.threads == 1).all() and (sm.compile_s > 0).all()
    for _, run in ts.groupby("run_id"):
        assert run.t.tolist() == pytest.approx([0.0, 0.1, 0.2, 0.3], abs=1e-12)
        assert run.total_mass.nunique() == 1
        assert run.flagged_fraction.max() == 0.0 and run.max_shift_over_dx.max() == 0.0
    params = json.loads(sm.params.iloc[0])
    assert params["solver"]["cfl"] == 1.5 and params["case"]["A0"] == 0.5
    assert meta["invocations"][0]["runs"][0]["solver_params"] == {"cfl": "1.5"}
    # a second call into the same folder adds runs, leaves no temp files
    again = shiftbench("run", "oscillating_droplet", "--shifter", "no_shifting", "--dx", "0.1",
                       "--t-end", "0.1", "--output", str(tmp_path), "--quiet")
    assert again.returncode == 0
    assert len(pd.read_parquet(tmp_path / "summary.parquet")) == 3
    assert not list(tmp_path.glob(".*tmp"))


def test_sample_times_include_paper_instants():
    times = sample_times(20.0, 0.05, (15.687, 20.0))
    assert times[0] == 0.0 and times[-1] == 20.0 and 15.687 in times
    assert len(times) == 402
    assert list(sample_times(0.12, 0.05, (15.687,))) == pytest.approx([0, 0.05, 0.1, 0.12])


def test_default_threads_never_exceed_the_free_cores(monkeypatch):
    """Without --threads a run gets no more threads than cores are free at its start (more
    would spin and inflate every CPU time); --threads is taken as given."""
    from shiftbench import cli, machine
    monkeypatch.setattr(machine, "free_cores", lambda: 1)
    assert cli._threads(None, 2) == 1
    assert any("1 thread(s) instead of 2" in note for note in cli._notes)
    cli._notes.clear()
    assert cli._threads(2) == 2
    monkeypatch.setattr(machine, "free_cores", lambda: 8)
    assert cli._threads(None, 1) == 1


def test_count_instructions_without_valgrind_is_one_line(tmp_path):
    """Checked before any run: no valgrind on the PATH is a one-line error, exit 2."""
    out = shiftbench("run", "oscillating_droplet", "--shifter", "no_shifting",
                     "--count-instructions", "5", "--output", tmp_path / "res",
                     env={"PATH": str(tmp_path), "HOME": str(tmp_path)})
    assert out.returncode == 2, out.stderr
    assert "--count-instructions needs valgrind" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and not (tmp_path / "res").exists()


def test_instruction_counts_become_relative_instructions(tmp_path):
    """A count written into a run's summary row (results.annotate_run) is divided by the
    baseline's of the same cell in relative_cpu.csv; runs without one stay empty."""
    from shiftbench import report, results
    out = shiftbench("run", "oscillating_droplet", "--shifter", "no_shifting", "--shifter",
                     "delta_plus", "--dx", "0.1", "--t-end", "0.05", "--repeat", "2",
                     "--output", str(tmp_path), "--quiet", "--threads", "1")
    assert out.returncode == 0, out.stderr
    sm = pd.read_parquet(tmp_path / "summary.parquet")
    first = sm[sm.repeat == 0].set_index("shifter").run_id
    results.annotate_run(tmp_path, first["no_shifting"], {
        "instructions_per_step": 4.0e6, "instructions_steps": 5, "instructions_target": "t"})
    results.annotate_run(tmp_path, first["delta_plus"], {
        "instructions_per_step": 5.0e6, "instructions_steps": 5, "instructions_target": "t"})
    again = pd.read_parquet(tmp_path / "summary.parquet")
    assert len(again) == 4 and again.instructions_per_step.notna().sum() == 2
    report.build(tmp_path, tmp_path / "report")
    rel = pd.read_csv(tmp_path / "report" / "relative_cpu.csv").set_index("label")
    assert rel.loc["delta_plus", "relative_instructions"] == pytest.approx(1.25)
    assert rel.loc["no_shifting", "relative_instructions"] == 1.0
    assert rel.loc["delta_plus", "repeats"] == 2  # the CPU ratios still use both repetitions
    assert "relative_instructions" in (tmp_path / "report" / "relative_cpu.md").read_text()


def test_an_interrupted_count_leaves_no_valgrind_running(tmp_path, monkeypatch):
    """Ctrl-C or SIGTERM while the two counting processes run: both are ended before the
    interruption goes on (they would otherwise run on for minutes)."""
    import signal
    import time
    from shiftbench import instructions
    from shiftbench.spec import RunSpec
    tool = tmp_path / "valgrind"
    tool.write_text("#!/bin/sh\nexec sleep 60\n")
    tool.chmod(0o755)
    started = []
    popen = subprocess.Popen

    def recording_popen(*args, **kw):
        started.append(popen(*args, **kw))
        return started[-1]

    monkeypatch.setattr(instructions, "valgrind", lambda: str(tool))
    monkeypatch.setattr(instructions, "_child", lambda spec, steps, dirs: [str(steps)])
    monkeypatch.setattr(instructions.subprocess, "run",
                        lambda *a, **k: subprocess.CompletedProcess(a, 0, "", ""))
    monkeypatch.setattr(instructions.subprocess, "Popen", recording_popen)

    def interrupt(*_):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGALRM, interrupt)
    signal.setitimer(signal.ITIMER_REAL, 0.5)
    try:
        begun = time.monotonic()
        with pytest.raises(KeyboardInterrupt):
            instructions.count(RunSpec("oscillating_droplet", "no_shifting"), 5)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
    alive = [p for p in started if p.poll() is None]
    for p in alive:  # what the fix must do, so that a failing test leaves nothing behind
        p.kill()
        p.wait()
    assert len(started) == 2 and time.monotonic() - begun < 10
    assert not alive, f"{len(alive)} counting process(es) left running"
