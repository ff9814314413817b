"""Inputs a hostile or careless user gives: one configuration is one run id, values keep their
type, sizes are refused before work (issue: results never lost, never mislabelled)."""
import os
import subprocess
import sys

import pytest

from shiftbench.spec import RunSpec, canonical, parse_variant, unique
from shiftbench.suite import load, plan

from command import shiftbench



def spec(params, **kw):
    return RunSpec("oscillating_droplet", "lniips", shifter_params=params,
                   case_params={"dx": 0.1, "t_end": 0.01}, **kw)


def test_one_configuration_is_one_run_id(registry):
    a, b = canonical(registry, spec({"cap": "0.1"})), canonical(registry, spec({"cap": "0.10"}))
    assert a.run_id(0.1) == b.run_id(0.1)
    plain, empty = (canonical(registry, spec(parse_variant(v)[1])) for v in ("lniips", "lniips[]"))
    assert len(unique([plain, empty, a, b], registry)) == 2


def test_a_key_given_twice_is_an_error():
    out = shiftbench("run", "oscillating_droplet", "--shifter", "lniips[cap=0.1,cap=0.2]")
    assert out.returncode == 2 and "gives 'cap' twice" in out.stderr


def test_a_swept_value_given_twice_runs_once(tmp_path, registry):
    path = tmp_path / "s.toml"
    path.write_text('name = "s"\ncase = "oscillating_droplet"\nshifters = ["no_shifting"]\n'
                    '[params.case]\ndx = [0.1, 0.1]\nt_end = 0.01\n')
    specs, _ = plan(load(str(path), registry), registry)
    assert len(specs) == 1


@pytest.mark.parametrize("line,message", [
    ("[params.case]\nt_end = true", "parameter 'oscillating_droplet.t_end' expects float, got True"),
    ("[params.lniips]\nrebuild = 0.5", "parameter 'lniips.rebuild' expects bool, got 0.5"),
    ("[params.lniips]\ncg_maxiter = true", "parameter 'lniips.cg_maxiter' expects int, got True"),
])
def test_toml_values_keep_their_type(tmp_path, registry, line, message):
    path = tmp_path / "s.toml"
    path.write_text('name = "s"\ncase = "oscillating_droplet"\nshifters = ["lniips"]\n' + line + "\n")
    out = shiftbench("suite", "--config", str(path), "--output", str(tmp_path / "out"))
    assert out.returncode == 2, out.stderr
    assert message in out.stderr and len(out.stderr.strip().splitlines()) == 1


def test_absurd_repetitions_are_refused_at_once(tmp_path):
    out = shiftbench("run", "oscillating_droplet", "--shifter", "no_shifting", "--repeat",
                     "100000000", "--output", str(tmp_path / "o"))
    assert out.returncode == 2 and "more than 500 runs" in out.stderr
    path = tmp_path / "s.toml"
    path.write_text('name = "s"\ncase = "oscillating_droplet"\nshifters = ["no_shifting"]\n')
    out = shiftbench("suite", "--config", str(path), "--repeat", "10000000")
    assert out.returncode == 2 and "10000000 runs (more than 500)" in out.stderr


@pytest.mark.parametrize("where,message", [("dir", "is a folder"), ("/dev/null", "not a regular file")])
def test_a_config_that_is_no_file(tmp_path, where, message):
    target = str(tmp_path) if where == "dir" else where
    out = shiftbench("suite", "--config", target)
    assert out.returncode == 2 and message in out.stderr


@pytest.mark.parametrize("args,message", [
    (["run", "oscillating_droplet", "--shifter", "no_shifting", "--output", ""],
     "--output must name a folder"),
    (["suite", "table2", "--jobs", "2", "--timeout", "-5"], "--timeout must be a number of seconds > 0"),
    (["suite", "table2", "--jobs", "64"], "--jobs 64 exceeds the"),
    (["run", "oscillating_droplet", "--shifter", "no_shifting", "--param", "case.Omega=1e200"],
     "must be <= 1e+06"),
    (["run", "elliptical_drop", "--shifter", "no_shifting", "--param", "case.A0=1e-300"],
     "must be >= 1e-06"),
    (["run", "moving_square", "--shifter", "no_shifting", "--param", "case.Re=1e-300"],
     "days of computing"),
    (["run", "oscillating_droplet", "--shifter", "no_shifting", "--param", "solver.cfl=1e-300"],
     "days of computing"),
    (["run", "oscillating_droplet", "--shifter", "no_shifting", "--timeout", "1e300"],
     "and at most 3.2e+07 (a year)"),
    (["run", "taylor_green", "--shifter", "no_shifting", "--param",
      "solver.background_pressure=2"], "has no effect with transport=none"),
    (["suite", "table2", "--profile", ""], "has no profile ''"),
])
def test_bad_run_settings_are_refused_before_work(tmp_path, args, message):
    out = shiftbench(*args, cwd=tmp_path)
    assert out.returncode == 2 and message in out.stderr, out.stderr
    assert not any(tmp_path.iterdir())  # nothing written


def test_timeout_zero_leaves_no_folder(tmp_path):
    out = shiftbench("run", "oscillating_droplet", "--shifter", "no_shifting", "--timeout", "0",
                     "--output", str(tmp_path / "o"))
    assert out.returncode == 2 and not (tmp_path / "o").exists()


def test_more_workers_than_cores_count_as_busy():
    from shiftbench import machine
    state = {"load": 9.75, "governor": "x", "affinity": 2}
    assert machine.hygiene(state, state, 64)["machine_busy"]
    quiet = {**state, "load": 1.2}
    assert not machine.hygiene(quiet, quiet, 2)["machine_busy"]


def _tbb_usable() -> bool:
    try:
        import numba.np.ufunc.tbbpool  # noqa: F401
        return True
    except ImportError:
        return False


@pytest.mark.parametrize("env,message", [
    ({"NUMBA_NUM_THREADS": "0"}, "NUMBA_NUM_THREADS='0' must be a whole number >= 1"),
    ({"NUMBA_NUM_THREADS": "two"}, "NUMBA_NUM_THREADS='two' must be a whole number >= 1"),
    ({"NUMBA_THREADING_LAYER": "fastest"}, "NUMBA_THREADING_LAYER='fastest' is not one of"),
    pytest.param({"NUMBA_THREADING_LAYER": "tbb"}, "that threading layer is not usable here",
                 marks=pytest.mark.skipif(_tbb_usable(), reason="TBB is installed here")),
    ({"SHIFTBENCH_KERNEL": "cubic"},
     "SHIFTBENCH_KERNEL='cubic' is not a kernel; choose one of wendland_c2, quintic_spline"),
])
def test_numba_settings_from_the_environment_are_one_line(tmp_path, env, message):
    out = shiftbench("run", "oscillating_droplet", "--shifter", "no_shifting", "--output",
                     tmp_path / "o", env={**os.environ, **env})
    assert out.returncode == 2 and message in out.stderr, out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and not (tmp_path / "o").exists()


def test_a_cache_path_that_loops_is_one_line_and_version_still_works(tmp_path):
    (tmp_path / "a").symlink_to(tmp_path / "b")
    (tmp_path / "b").symlink_to(tmp_path / "a")
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "a")}
    version = shiftbench("--version", env=env)
    assert version.returncode == 0 and "plugin API" in version.stdout, version.stderr
    run = shiftbench("run", "oscillating_droplet", "--shifter", "no_shifting", env=env)
    assert run.returncode == 2 and "is a symbolic link loop" in run.stderr, run.stderr
    assert len(run.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("where, message", [("file", "is not a folder"),
                                             ("file/sub", "cannot be created")])
def test_a_cache_folder_that_cannot_be_used_is_one_line(tmp_path, where, message):
    """NUMBA_CACHE_DIR on a file, or below one: numba would compile on in every process
    without a word (a run measured compile 40 s inside it); the command refuses instead."""
    (tmp_path / "file").write_text("a user's file")
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / where)}
    run = shiftbench("run", "oscillating_droplet", "--shifter", "no_shifting", "--output",
                     tmp_path / "o", env=env)
    assert run.returncode == 2 and message in run.stderr, run.stderr
    assert len(run.stderr.strip().splitlines()) == 1 and not (tmp_path / "o").exists()
    assert (tmp_path / "file").read_text() == "a user's file"


def test_a_closed_standard_output_is_one_line():
    out = subprocess.run(f"{sys.executable} -m shiftbench list >&-", shell=True,
                         stderr=subprocess.PIPE, text=True, timeout=120)
    assert out.returncode == 2 and "standard output is closed" in out.stderr, out.stderr
    assert len(out.stderr.strip().splitlines()) == 1


def test_a_closed_standard_error_changes_nothing_else():
    """Its messages go nowhere; the command still runs and exits as it would (a bad
    argument: 2, not 1 from a failed write)."""
    ok = subprocess.run(f"{sys.executable} -m shiftbench list cases 2>&-", shell=True,
                        stdout=subprocess.PIPE, text=True, timeout=120)
    assert ok.returncode == 0 and "oscillating_droplet" in ok.stdout
    bad = subprocess.run(f"{sys.executable} -m shiftbench list nope 2>&-", shell=True,
                         stdout=subprocess.PIPE, text=True, timeout=120)
    assert bad.returncode == 2


def test_a_profile_that_needs_another_kernel_is_one_line(tmp_path):
    """The sensitivity suite's quintic_spline profile under the default kernel: one line that
    names the variable to set, exit 2, nothing run; under that kernel the plan is made."""
    args = ["suite", "sensitivity", "--profile", "quintic_spline", "--dry-run", "--output",
            str(tmp_path / "o")]
    out = shiftbench(*args, env={k: v for k, v in os.environ.items() if k != "SHIFTBENCH_KERNEL"})
    assert out.returncode == 2, out.stderr
    assert "runs the kernel quintic_spline: set SHIFTBENCH_KERNEL=quintic_spline" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and not (tmp_path / "o").exists()
    ok = shiftbench(*args, env={**os.environ, "SHIFTBENCH_KERNEL": "quintic_spline"})
    assert ok.returncode == 0 and "3 of 3 run(s) to make" in ok.stdout, ok.stderr


def test_another_kernel_is_another_run(monkeypatch):
    """The kernel is part of a run's identity and its cell's, but only when it is not the
    default: every run id made before the kernel could be chosen stays the same."""
    from shiftbench.spec import RunSpec
    spec = RunSpec("oscillating_droplet", "lniips", "wcsph", {"dx": 0.05}, {}, {}, 0, 0.05)
    monkeypatch.delenv("SHIFTBENCH_KERNEL", raising=False)
    default = (spec.config_hash(), spec.cell())
    # what the code before the kernel choice gave this spec (fc03f0e)
    assert default == ("02c64fcb", "oscillating_droplet.f54e397a.r0")
    monkeypatch.setenv("SHIFTBENCH_KERNEL", "wendland_c2")
    assert (spec.config_hash(), spec.cell()) == default
    monkeypatch.setenv("SHIFTBENCH_KERNEL", "quintic_spline")
    other = (spec.config_hash(), spec.cell())
    assert other[0] != default[0] and other[1] != default[1]
