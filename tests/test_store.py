"""The result store against a hostile user: no result lost, none mislabelled, every damaged
input a one-line error (tiny runs: droplet dx 0.1, t_end 0.01)."""
import json
import subprocess
import sys
import textwrap

import pandas as pd
import pytest

from shiftbench import results

from command import shiftbench

OK = """
name = "ok"
case = "oscillating_droplet"
shifters = ["no_shifting", "delta_plus"]
threads = 1
[params.case]
dx = 0.1
t_end = 0.01
"""



@pytest.fixture
def ok(tmp_path):
    path = tmp_path / "ok.toml"
    path.write_text(OK)
    return path


def one_line_error(out, text):
    assert out.returncode == 2, out.stderr
    assert text in out.stderr, out.stderr
    assert "Traceback" not in out.stderr and len(out.stderr.strip().splitlines()) == 1


def test_a_stale_shard_never_overrides_a_newer_attempt(tmp_path, ok):
    out = tmp_path / "X"
    first = shiftbench("suite", "--config", str(ok), "--output", str(out), "--jobs", "2",
                       "--no-report", "--quiet")
    assert first.returncode == 0, first.stderr
    serial = shiftbench("suite", "--config", str(ok), "--output", str(out), "--force",
                        "--no-report", "--quiet")
    assert serial.returncode == 0, serial.stderr
    newer = results.read_summary(out).set_index("run_id")["attempt"]
    collected = shiftbench("collect", str(out))
    assert collected.returncode == 0 and "0 run(s) merged" in collected.stdout
    after = results.read_summary(out).set_index("run_id")["attempt"]
    pd.testing.assert_series_equal(after, newer)
    ts, sm, _ = results.load(out)
    assert set(ts["attempt"]) == set(sm["attempt"]) and len(ts) == 2 * 2
    # the worker's host had its clock a day ahead: its stale attempt is still the older one
    # (the coordinator's order of invocations decides, not finished_at)
    for shard in (out / results.SHARDS).glob("*/"):
        table = pd.read_parquet(shard / results.SUMMARY)
        table["finished_at"] += 86400.0
        table.to_parquet(shard / results.SUMMARY, index=False)
    skewed = shiftbench("collect", str(out))
    assert skewed.returncode == 0 and "0 run(s) merged" in skewed.stdout, skewed.stdout
    pd.testing.assert_series_equal(results.read_summary(out).set_index("run_id")["attempt"],
                                   newer)
    orders = [e["order"] for e in json.loads((out / results.META).read_text())["invocations"]]
    assert orders == sorted(set(orders))  # one place per invocation, in order


def test_extending_a_suite_reruns_the_whole_cell(tmp_path, ok):
    """A ratio is taken inside one cell and one command: extending a kept folder with another
    method reruns the cell's baseline too, and rows of another command get no ratio."""
    from shiftbench.registry import load
    from shiftbench.report import CaseReport, relative_cpu_table
    out = tmp_path / "X"
    assert shiftbench("suite", "--config", str(ok), "--output", str(out), "--no-report",
                      "--quiet").returncode == 0
    before = results.read_summary(out).set_index("label")["attempt"]
    more = shiftbench("suite", "--config", str(ok), "--output", str(out), "--no-report",
                      "--shifter", "no_shifting", "--shifter", "niips")
    assert more.returncode == 0, more.stderr
    assert "suite ok: 2 run(s) done" in more.stdout, more.stdout  # not "suite ok (None)"
    sm = results.read_summary(out).set_index("label")
    assert sm.loc["no_shifting", "attempt"] != before["no_shifting"]  # the baseline ran again
    assert sm.loc["delta_plus", "attempt"] == before["delta_plus"]  # not asked for: kept
    ts, sm, _ = results.load(out)
    cls = load().get("cases", "oscillating_droplet")
    rel = relative_cpu_table(CaseReport("oscillating_droplet", cls, ts, sm, out, tmp_path,
                                        "no_shifting"))
    assert set(rel["label"]) == {"no_shifting", "niips"}  # delta_plus's baseline is gone


BAD_CASE = textwrap.dedent('''
    import numpy as np
    from shiftbench import hookimpl
    from shiftbench_cases.oscillating_droplet import OscillatingDroplet
    class {name}(OscillatingDroplet):
        name = "{case}"
        def {method}
    @hookimpl
    def shiftbench_register_cases():
        return [{name}]
''')


@pytest.mark.parametrize("case,method,message", [
    ("reserved", "measure(self, state, t, ctx):\n            return {'t': 999.0, 'dx': 1.0, 'x': 1.0}",
     "reserved.measure() returns the runner's own columns: dx, t"),
    ("wrong_shape", "build(self, eos):\n            s = super().build(eos)\n"
                    "            s.data = np.zeros((3, s.n))\n            return s",
     "wrong_shape.build(): data has shape (3, 316), expected (5, N)"),
    ("int_key", "measure(self, state, t, ctx):\n            return {1: 0.5}",
     "int_key.measure(): column name 1 (an identifier of at most 64 characters)"),
    ("long_key", "measure(self, state, t, ctx):\n            return {'k' * 100000: 0.5}",
     "long_key.measure(): column name 'kkkkkkkkkk"),
    ("text_value", "measure(self, state, t, ctx):\n            return {'axis_error_a': 'big'}",
     "text_value.measure(): 'axis_error_a' is str, not a number"),
    ("many", "measure(self, state, t, ctx):\n            return {f'm{k}': 0.0 for k in range(5000)}",
     "many.measure(): 5000 columns, at most 200"),
    ("text_snapshot", "snapshot_fields(self, state, t):\n            return {'phase': ['liquid'] * state.n}",
     "text_snapshot.snapshot_fields(): 'phase' holds <U6, expected numbers"),
])
def test_a_case_that_breaks_the_contract_fails_its_run_not_the_process(tmp_path, case, method,
                                                                       message):
    plugins = tmp_path / "plugins"
    plugins.mkdir()
    (plugins / "bad.py").write_text(BAD_CASE.format(name="Bad", case=case, method=method))
    out = shiftbench("run", case, "--plugins-dir", str(plugins), "--shifter", "no_shifting",
                     "--dx", "0.1", "--t-end", "0.01", "--output", str(tmp_path / "r"),
                     "--quiet")
    assert out.returncode == 1, out.stderr  # a failed run, said so, no signal
    sm = results.read_summary(tmp_path / "r")
    assert sm.status.item() == "failed" and message in sm.reason.item()
    check = shiftbench("check-plugin", case, "--plugins-dir", str(plugins))
    assert check.returncode == 1 and message.split(":")[-1].strip()[:20] in check.stdout


@pytest.mark.parametrize("code", ["import sys\nsys.exit(3)\n", "raise KeyboardInterrupt\n"])
def test_a_plugin_that_exits_at_import_is_unavailable(tmp_path, code):
    plugins = tmp_path / "plugins"
    plugins.mkdir()
    (plugins / "quits.py").write_text(code)
    out = shiftbench("list", "--plugins-dir", str(plugins))
    assert out.returncode == 0 and "quits" in out.stdout and "Traceback" not in out.stderr


@pytest.mark.parametrize("name,content,message", [
    ("meta.json", '{"invocations": [1, "x", null]}', "meta.json' is damaged"),
    ("meta.json", "{not json", "meta.json' is damaged"),
])
def test_damaged_files_are_one_line_errors(tmp_path, ok, name, content, message):
    out = tmp_path / "X"
    assert shiftbench("suite", "--config", str(ok), "--output", str(out), "--no-report",
                      "--quiet").returncode == 0
    (out / name).write_text(content)
    one_line_error(shiftbench("report", str(out)), message)
    shard = out / results.SHARDS / "s"
    shard.mkdir(parents=True)
    for f in (results.SUMMARY, results.TIMESERIES):
        (shard / f).write_bytes((out / f).read_bytes())
    (shard / results.META).write_text("{not json")
    one_line_error(shiftbench("collect", str(out)), "is damaged")


@pytest.mark.parametrize("damage,message", [
    (lambda sm: pd.concat([sm, sm.iloc[:1]]), "times (shiftbench writes one row per run)"),
    (lambda sm: sm.assign(status=5), "status column holds something other than text"),
])
def test_a_tampered_summary_is_refused(tmp_path, ok, damage, message):
    out = tmp_path / "X"
    assert shiftbench("suite", "--config", str(ok), "--output", str(out), "--no-report",
                      "--quiet").returncode == 0
    damage(pd.read_parquet(out / results.SUMMARY)).to_parquet(out / results.SUMMARY, index=False)
    one_line_error(shiftbench("report", str(out)), message)


def test_status_counts_this_suites_cells(tmp_path, ok):
    out = tmp_path / "F"
    assert shiftbench("run", "oscillating_droplet", "--shifter", "lniips", "--dx", "0.1",
                      "--t-end", "0.01", "--output", str(out), "--quiet").returncode == 0
    (out / "jobs.json").write_text('{"jobs": 5}')  # garbage from elsewhere: not read
    status = shiftbench("suite", "--config", str(ok), "--output", str(out), "--status")
    assert status.returncode == 0, status.stderr
    assert "cells 0 done, 0 failed, 1 not done" in status.stdout


THREAD = textwrap.dedent('''
    import threading, time
    from shiftbench import Shifter, hookimpl
    class Spawns(Shifter):
        name = "spawns"
        description = "starts a non-daemon thread that never ends"
        def setup(self, case, solver):
            threading.Thread(target=lambda: time.sleep(10 ** 6)).start()
    @hookimpl
    def shiftbench_register_shifters():
        return [Spawns]
''')


def test_a_thread_left_running_does_not_keep_the_command_alive(tmp_path):
    plugins = tmp_path / "plugins"
    plugins.mkdir()
    (plugins / "spawns.py").write_text(THREAD)
    out = shiftbench("run", "oscillating_droplet", "--plugins-dir", plugins, "--shifter", "spawns",
                     "--dx", "0.1", "--t-end", "0.01", "--output", tmp_path / "r", "--quiet")
    assert out.returncode == 0, out.stderr
    assert results.read_summary(tmp_path / "r").status.item() == "completed"


@pytest.mark.parametrize("text,message", [
    ('time = "abc"', "[slurm] time must be a whole number >= 1, got 'abc'"),
    ('cpus_per_task = "four"', "[slurm] cpus_per_task must be a whole number >= 1"),
    ("array_parallelism = -5", "[slurm] array_parallelism must be a whole number >= 1, got -5"),
    ("time = -10", "[slurm] time must be a whole number >= 1, got -10"),
    ('setup = "module load python"', "[slurm] setup must be a list of shell lines"),
    ('partition = "compute\\n#SBATCH --wrap=x"', "[slurm] partition must be one line of text"),
])
def test_parallel_configs_are_checked(tmp_path, text, message):
    from shiftbench.api import ParameterError
    from shiftbench.executors import load_parallel_config
    path = tmp_path / "p.toml"
    path.write_text("[slurm]\n" + text + "\n")
    with pytest.raises(ParameterError) as err:
        load_parallel_config(str(path))
    assert message in str(err.value)
    path.write_text("slurm = 5\n")
    with pytest.raises(ParameterError, match="must be a table"):
        load_parallel_config(str(path))


def test_a_full_disk_is_one_line(tmp_path, ok):
    """ulimit -f: a write past the limit fails with EFBIG, as a full disk fails with ENOSPC."""
    out = tmp_path / "X"
    code = ("import resource, sys; resource.setrlimit(resource.RLIMIT_FSIZE, (30 * 1024, "
            "30 * 1024)); from shiftbench.cli import entry; sys.argv = ['shiftbench'] + "
            "sys.argv[1:]; entry()")
    done = subprocess.run([sys.executable, "-c", code, "suite", "--config", str(ok), "--output",
                           str(out), "--no-report", "--quiet"], capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 1, done.stderr
    assert "Traceback" not in done.stderr
    assert done.stderr.strip().splitlines()[-1].startswith("shiftbench: error: the disk is full")
    results.check_tables(out)  # what is there is readable


def test_a_planted_snapshot_link_is_refused_before_work(tmp_path):
    out, elsewhere = tmp_path / "OUT", tmp_path / "elsewhere"
    out.mkdir()
    elsewhere.mkdir()
    (out / "snapshots").symlink_to(elsewhere)
    one_line_error(shiftbench("run", "oscillating_droplet", "--shifter", "no_shifting", "--dx",
                              "0.1", "--t-end", "0.01", "--output", str(out), "--quiet"),
                   "is a link out of the results folder")
    assert not any(elsewhere.iterdir())


def test_report_says_when_a_case_is_not_registered_and_sorts_by_dx(tmp_path, ok):
    out = tmp_path / "X"
    for dx in ("0.1", "0.08"):
        assert shiftbench("run", "oscillating_droplet", "--shifter", "no_shifting", "--dx", dx,
                          "--t-end", "0.01", "--output", str(out), "--quiet").returncode == 0
    rep = shiftbench("report", str(out), "--no-figures")  # what is checked is tables and text
    assert rep.returncode == 0, rep.stderr
    acc = pd.read_csv(out / "report" / "accuracy.csv")
    assert list(acc["dx"]) == sorted(acc["dx"], reverse=True)
    hidden = shiftbench("report", str(out), "--block", "oscillating_droplet", "--no-figures")
    assert hidden.returncode == 0
    assert "case 'oscillating_droplet' is not registered here" in hidden.stderr


EXITS = textwrap.dedent('''
    import os
    from shiftbench import Shifter, hookimpl
    class Quits(Shifter):
        name = "quits"
        description = "ends the process at its second shift"
        def setup(self, case, solver):
            self.calls = 0
        def shift(self, state, ctx):
            self.calls += 1
            if self.calls == 2:
                os._exit(0)
            return super().shift(state, ctx)
    @hookimpl
    def shiftbench_register_shifters():
        return [Quits]
''')


def test_a_plugin_that_ends_the_process_fails_its_run(tmp_path):
    plugins = tmp_path / "plugins"
    plugins.mkdir()
    (plugins / "quits.py").write_text(EXITS)
    out = shiftbench("run", "oscillating_droplet", "--plugins-dir", str(plugins), "--shifter",
                     "no_shifting", "--shifter", "quits", "--shifter", "delta_plus", "--dx", "0.1",
                     "--t-end", "0.05", "--output", str(tmp_path / "r"), "--quiet")
    assert out.returncode == 1, out.stderr
    sm = results.read_summary(tmp_path / "r").set_index("shifter")
    assert sm.loc["quits", "status"] == "failed" and "os._exit(0)" in sm.loc["quits", "reason"]
    assert (sm.loc[["no_shifting", "delta_plus"], "status"] == "completed").all()
    check = shiftbench("check-plugin", "quits", "--plugins-dir", str(plugins))
    assert check.returncode == 1 and "os._exit(0)" in check.stdout


def test_a_damaged_shard_is_found_before_any_work(tmp_path, ok):
    out = tmp_path / "X"
    (out / results.SHARDS / "zzz").mkdir(parents=True)
    (out / results.SHARDS / "zzz" / results.SUMMARY).write_bytes(b"garbage")
    done = shiftbench("suite", "--config", str(ok), "--output", str(out), "--jobs", "2",
                      "--no-report", "--quiet")
    one_line_error(done, "is damaged")
    assert not (out / results.SUMMARY).exists()  # no run started


def test_an_unregistered_case_gets_no_figures_of_another_cases_columns(tmp_path):
    out = tmp_path / "two"
    for case, t_end in (("oscillating_droplet", "0.01"), ("elliptical_drop", "0.001")):
        assert shiftbench("run", case, "--shifter", "no_shifting", "--dx", "0.1", "--t-end",
                          t_end, "--output", str(out), "--quiet").returncode == 0
    rep = shiftbench("report", str(out), "--block", "elliptical_drop")
    assert rep.returncode == 0 and "'elliptical_drop' is not registered here" in rep.stderr
    drawn = {p.name for p in (out / "report" / "elliptical_drop").glob("timeseries_*.png")}
    assert "timeseries_axis_error_minor.png" in drawn  # its own columns, drawn plainly
    assert not drawn & {"timeseries_a_sph.png", "timeseries_axis_error_a.png"}  # the droplet's


def test_two_collects_at_once_leave_every_run_once(tmp_path, ok):
    out = tmp_path / "X"
    first = shiftbench("suite", "--config", str(ok), "--output", str(out), "--jobs", "2",
                       "--no-report", "--quiet")
    assert first.returncode == 0, first.stderr
    expected = results.read_summary(out).set_index("run_id")["attempt"].sort_index()
    for name in (results.SUMMARY, results.TIMESERIES):
        (out / name).unlink()  # the shards remain: collect merges them again
    procs = [subprocess.Popen([sys.executable, "-m", "shiftbench", "collect", str(out)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    for p in procs:
        _, err = p.communicate(timeout=120)
        assert p.returncode == 0, err
    sm = results.read_summary(out)
    assert sm["run_id"].is_unique
    pd.testing.assert_series_equal(sm.set_index("run_id")["attempt"].sort_index(), expected)
    ts, sm, _ = results.load(out)
    assert len(ts) == len(ts.drop_duplicates(["run_id", "t"]))
