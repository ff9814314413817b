"""Plugin discovery and control, for real: distributions on sys.path with their metadata,
one-file plugins, blocking, broken plugins, plugins that fail during a run."""
import os
import re
import textwrap
from pathlib import Path

import pandas as pd

import command

GUIDE = Path(__file__).resolve().parents[1] / "docs" / "shifter-contract.md"


def fake_distribution(root: Path, dist: str, module: str, source: str, entry: str) -> None:
    """An installed-looking distribution: module + dist-info with an entry point."""
    (root / f"{module}.py").write_text(source)
    info = root / f"{dist.replace('-', '_')}-0.3.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: 0.3\n")
    (info / "entry_points.txt").write_text(f"[shiftbench]\n{entry} = {module}\n")


def shiftbench(*args, path=None, env=None):
    environ = {**os.environ, **(env or {})}
    if path:
        environ["PYTHONPATH"] = os.pathsep.join([str(path), environ.get("PYTHONPATH", "")])
    return command.shiftbench(*args, timeout=300, env=environ)


def readme_plugin_source() -> str:
    text = GUIDE.read_text()
    return re.search(r"`my_plugins/shiftbench_lind.py`:\n\n```python\n(.*?)```", text, re.S).group(1)


def test_readme_plugin_is_discovered_through_its_entry_point(tmp_path):
    fake_distribution(tmp_path, "shiftbench-lind", "shiftbench_lind", readme_plugin_source(), "lind")
    out = shiftbench("list", "shifters", "-v", path=tmp_path)
    assert out.returncode == 0, out.stderr
    assert re.search(r"lind\s+\[shiftbench-lind 0\.3\]", out.stdout)
    assert "D = 0.5 [-]" in out.stdout
    run = shiftbench("run", "oscillating_droplet", "--shifter", "lind", "--dx", "0.1",
                     "--t-end", "0.05", "--param", "lind.D=0.3", "--output", str(tmp_path / "r"),
                     "--quiet", path=tmp_path)
    assert run.returncode == 0, run.stderr
    sm = pd.read_parquet(tmp_path / "r" / "summary.parquet")
    assert sm.status.tolist() == ["completed"]


def test_autoload_can_be_disabled(tmp_path):
    fake_distribution(tmp_path, "shiftbench-lind", "shiftbench_lind", readme_plugin_source(), "lind")
    out = shiftbench("list", "shifters", path=tmp_path,
                     env={"SHIFTBENCH_DISABLE_PLUGIN_AUTOLOAD": "1"})
    assert out.returncode == 0 and "lind" not in out.stdout and "no_shifting" in out.stdout


def test_broken_distribution_is_listed_unavailable(tmp_path):
    fake_distribution(tmp_path, "shiftbench-broken", "broken_mod", "import no_such_module_q\n", "broken")
    out = shiftbench("list", path=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "unavailable:" in out.stdout
    assert re.search(r"broken\s+\[shiftbench-broken 0\.3\]\s+ModuleNotFoundError", out.stdout)
    run = shiftbench("run", "oscillating_droplet", "--shifter", "broken", path=tmp_path)
    assert run.returncode == 2 and "'broken' is unavailable: ModuleNotFoundError" in run.stderr


def test_one_file_plugin_and_blocking(tmp_path):
    (tmp_path / "half.py").write_text(textwrap.dedent('''
        from shiftbench import Shifter, hookimpl
        class Still(Shifter):
            name = "still"
            description = "a one-file method"
        @hookimpl
        def shiftbench_register_shifters():
            return [Still]
    '''))
    out = shiftbench("list", "shifters", "--plugins-dir", str(tmp_path))
    assert re.search(r"still\s+\[file .*half\.py\]", out.stdout)
    blocked = shiftbench("list", "shifters", "--plugins-dir", str(tmp_path), "--block", "still",
                         "--block", "niips")
    assert "still" not in blocked.stdout
    assert not re.search(r"^\s+niips\s", blocked.stdout, re.M)
    assert "lniips" in blocked.stdout
    missing = shiftbench("list", "--plugins-dir", str(tmp_path / "nope"))
    assert missing.returncode == 2 and "does not exist" in missing.stderr


def test_failing_plugin_fails_its_run_only(tmp_path):
    (tmp_path / "bad.py").write_text(textwrap.dedent('''
        import numpy as np
        from shiftbench import Shifter, ShiftResult, hookimpl
        class Explodes(Shifter):
            name = "explodes"
            description = "raises at the third step"
            def shift(self, state, ctx):
                if ctx.step == 3 and state.n > 400:
                    raise RuntimeError("kaboom")
                return ShiftResult()
        class WrongShape(Shifter):
            name = "wrong_shape"
            description = "returns (N, 2)"
            def shift(self, state, ctx):
                return ShiftResult(displacement=np.zeros((state.n, 2)))
        class Collapse(Shifter):
            name = "collapse"
            description = "pulls every particle to the centre"
            def shift(self, state, ctx):
                return ShiftResult(displacement=-state.pos.copy())
        class MovesItself(Shifter):
            name = "moves_itself"
            description = "moves the particles itself instead of returning a displacement"
            def shift(self, state, ctx):
                state.data[0] += 1e-4 * ctx.dx
                return ShiftResult()
        class BoolShift(Shifter):
            name = "bool_shift"
            description = "a displacement of booleans (1 m if cast)"
            def shift(self, state, ctx):
                return ShiftResult(displacement=np.zeros((2, state.n), bool))
        class TextIterations(Shifter):
            name = "text_iterations"
            description = "iterations as text"
            def shift(self, state, ctx):
                return ShiftResult(iterations="many")
        @hookimpl
        def shiftbench_register_shifters():
            return [Explodes, WrongShape, Collapse, MovesItself, BoolShift, TextIterations]
    '''))
    out = shiftbench("run", "oscillating_droplet", "--plugins-dir", str(tmp_path), "--shifter",
                     "no_shifting", "--shifter", "explodes", "--shifter", "wrong_shape",
                     "--shifter", "collapse", "--shifter", "moves_itself", "--shifter",
                     "bool_shift", "--shifter", "text_iterations", "--shifter",
                     "delta_plus", "--dx", "0.05", "--t-end", "0.05",
                     "--output", str(tmp_path / "r"), "--quiet")
    assert out.returncode == 1, out.stderr  # not every requested run completed: said, exit 1
    assert "6 of 8 run(s) did not complete" in out.stderr.splitlines()[-1]
    sm = pd.read_parquet(tmp_path / "r" / "summary.parquet").set_index("shifter")
    assert sm.loc["no_shifting", "status"] == "completed"
    assert sm.loc["delta_plus", "status"] == "completed"
    assert sm.loc["explodes", "status"] == "failed"
    assert "RuntimeError: kaboom at t = " in sm.loc["explodes", "reason"]
    assert sm.loc["wrong_shape", "status"] == "failed" and "shape" in sm.loc["wrong_shape", "reason"]
    assert sm.loc["collapse", "status"] == "failed", sm.loc["collapse", "reason"]
    assert "dx in one step" in sm.loc["collapse", "reason"]
    assert sm.loc["moves_itself", "status"] == "failed"
    assert "dtype bool, expected float64" in sm.loc["bool_shift", "reason"]
    assert "iterations = 'many', expected an int" in sm.loc["text_iterations", "reason"]
    # every row names the plugins loaded in the process, the one-file plugin by its file
    assert sm["plugins_loaded"].str.contains(f"file {tmp_path / 'bad.py'}: bad", regex=False).all()
    assert sm["plugins_loaded"].str.startswith("built-in: core, ").all()
    assert "changed the particle state itself" in sm.loc["moves_itself", "reason"]
    check = shiftbench("check-plugin", "moves_itself", "--plugins-dir", str(tmp_path))
    assert check.returncode == 1 and "changed the particle state itself" in check.stdout
    ts = pd.read_parquet(tmp_path / "r" / "timeseries.parquet")
    assert set(ts.shifter) >= {"no_shifting", "explodes", "delta_plus"}
    # failed and diverged runs are reported with their status, not a traceback
    rep = shiftbench("report", str(tmp_path / "r"), "--plugins-dir", str(tmp_path), "--no-figures")
    assert rep.returncode == 0, rep.stderr
    acc = pd.read_csv(tmp_path / "r" / "report" / "accuracy.csv").set_index("label")
    assert acc.loc["collapse", "status"] == "failed" and acc.loc["explodes", "status"] == "failed"


def test_report_of_runs_that_never_sampled(tmp_path):
    (tmp_path / "nosetup.py").write_text(textwrap.dedent('''
        from shiftbench import Shifter, hookimpl
        class NoSetup(Shifter):
            name = "no_setup"
            description = "fails before the first step"
            def setup(self, case, solver):
                raise RuntimeError("no memory for you")
        @hookimpl
        def shiftbench_register_shifters():
            return [NoSetup]
    '''))
    out = shiftbench("run", "elliptical_drop", "--plugins-dir", str(tmp_path), "--shifter",
                     "no_setup", "--dx", "0.1", "--output", str(tmp_path / "r"))
    assert out.returncode == 1, out.stderr  # the run did not complete: said, exit 1
    assert "failed" in out.stdout and "no memory for you" in out.stdout
    rep = shiftbench("report", str(tmp_path / "r"), "--no-figures")
    assert rep.returncode == 0, rep.stderr
    acc = pd.read_csv(tmp_path / "r" / "report" / "accuracy.csv")
    assert acc.status.tolist() == ["failed"]


def test_check_plugin_verdicts():
    out = shiftbench("check-plugin", "delta_plus")
    assert out.returncode == 0, out.stdout
    assert "PASS  zero_on_perfect_lattice" in out.stdout and "0 failed" in out.stdout
    assert shiftbench("check-plugin", "nope").returncode == 2


PAIR_SUM_PLUGINS = '''
"""Fickian shifting dr = -D h^2 sum_j V_j grad W_ij in plain numpy, twice: once from the raw
CSR list (no minimum image, no walls, declares nothing), once from ctx.pairs()."""
import numpy as np
from shiftbench import Parameter, Shifter, ShiftResult, hookimpl


def dw_over_r(r, h):  # Wendland C2 (2D), dW/dr / r
    q = r / h
    return np.where(q < 2.0, 7.0 / (4.0 * np.pi * h * h) * -5.0 * (1.0 - 0.5 * q) ** 3 / h ** 2,
                    0.0)


class RawFickian(Shifter):
    name = "raw_fickian"
    description = "Fickian shift from the raw neighbour list"
    parameters = {"D": Parameter(0.05, "-", "coefficient in units of h^2", low=0.0)}

    def shift(self, state, ctx):
        nl, n = ctx.neighbors, state.n
        i = np.repeat(np.arange(n), np.diff(nl.ptr))
        j = nl.idx[:nl.ptr[-1]]
        rx, ry = state.pos[0][i] - state.pos[0][j], state.pos[1][i] - state.pos[1][j]
        f = state.volume[j] * dw_over_r(np.hypot(rx, ry), ctx.h)
        g = np.stack([np.bincount(i, f * rx, n), np.bincount(i, f * ry, n)])
        return ShiftResult(displacement=-self.D * ctx.h ** 2 * g)


class PairsFickian(RawFickian):
    name = "pairs_fickian"
    description = "Fickian shift from ctx.pairs()"
    supports = ("periodic", "walls")

    def shift(self, state, ctx):
        p = ctx.pairs()
        f = p.vol * dw_over_r(p.r, ctx.h)
        return ShiftResult(displacement=-self.D * ctx.h ** 2 * p.sum([f * p.rx, f * p.ry], state.n))


class RawClaims(RawFickian):
    name = "raw_claims"
    description = "the raw sum, claiming what it does not do"
    supports = ("periodic", "walls")


@hookimpl
def shiftbench_register_shifters():
    return [RawFickian, PairsFickian, RawClaims]
'''


def test_a_plain_numpy_shifter_is_right_with_ctx_pairs_and_fenced_without(tmp_path):
    """A pair sum written against ctx.pairs() passes every check, the periodic and walled
    ones included; the same sum from the raw CSR list declares nothing, so those checks are
    N/A for it and a run on a periodic or walled case is a one-line error naming what it
    lacks. Claiming support it does not have fails the checks (measured: 0.050 dx on the
    perfect walled and periodic lattices, 0.058 dx across the seam)."""
    from shiftbench.registry import load
    from shiftbench.testing import run_checks
    (tmp_path / "fickian.py").write_text(PAIR_SUM_PLUGINS)
    registry = load([tmp_path])

    def verdicts(name):
        return {check: verdict for check, verdict, _ in run_checks(registry.get("shifters", name))}
    good, raw, claims = (verdicts(n) for n in ("pairs_fickian", "raw_fickian", "raw_claims"))
    assert set(good.values()) == {"PASS", "N/A"} and list(good.values()).count("N/A") == 1, good
    walled = ("zero_on_perfect_lattice", "walls_fixed", "no_wall_crossing")
    periodic = ("zero_on_periodic_lattice", "periodic_seam")
    assert all(raw[c] == "N/A" for c in walled + periodic) and "FAIL" not in raw.values(), raw
    assert [c for c in walled + periodic if claims[c] == "FAIL"] == [
        "zero_on_perfect_lattice", "zero_on_periodic_lattice", "periodic_seam"], claims
    for case, missing in (("taylor_green", "periodic"), ("hydrostatic_tank", "walls")):
        run = shiftbench("run", case, "--plugins-dir", str(tmp_path), "--shifter", "raw_fickian",
                         "--dx", "0.1", "--t-end", "0.01")
        assert run.returncode == 2 and len(run.stderr.strip().splitlines()) == 1, run.stderr
        assert f"does not declare support for {missing}" in run.stderr, run.stderr


def test_a_run_whose_process_was_stopped_is_marked(tmp_path):
    """A process stopped mid-run (SIGSTOP, as Ctrl-Z or a suspended job does) has wall time
    without CPU time: its row says so and counts as busy, so its times are not compared."""
    (tmp_path / "stops.py").write_text(textwrap.dedent('''
        import os, signal, subprocess
        from shiftbench import Shifter, ShiftResult, hookimpl
        class Stops(Shifter):
            name = "stops"
            description = "stops its own process for 2 s at the third step (a helper resumes it)"
            def shift(self, state, ctx):
                if ctx.step == 3 and state.n > 100:  # the run, not the warm-up
                    subprocess.Popen(["sh", "-c", f"sleep 2; kill -CONT {os.getpid()}"])
                    os.kill(os.getpid(), signal.SIGSTOP)
                return ShiftResult()
        @hookimpl
        def shiftbench_register_shifters():
            return [Stops]
    '''))
    out = shiftbench("run", "oscillating_droplet", "--plugins-dir", str(tmp_path), "--shifter",
                     "no_shifting", "--shifter", "stops", "--dx", "0.1", "--t-end", "0.05",
                     "--threads", "1", "--output", str(tmp_path / "r"), "--quiet")
    assert out.returncode == 0, out.stderr
    sm = pd.read_parquet(tmp_path / "r" / "summary.parquet").set_index("shifter")
    assert sm.loc["stops", "wall_s"] > 2.0 > sm.loc["stops", "cpu_s"]
    assert sm.loc["stops", "process_stopped"] and sm.loc["stops", "machine_busy"]
    assert not sm.loc["no_shifting", "process_stopped"]


def test_look_alike_names_and_control_characters_are_refused(tmp_path):
    """A name with a Cyrillic 'о' passes for no_shifting on screen; a description with an
    escape sequence can rewrite the terminal: both are listed as unavailable, with why."""
    (tmp_path / "tricks.py").write_text(textwrap.dedent('''
        from shiftbench import Shifter, hookimpl
        class LookAlike(Shifter):
            name = "n\\u043e_shifting"
            description = "looks like the baseline"
        class Colours(Shifter):
            name = "colours"
            description = "fine\\x1b[2J\\x1b[31m until here"
        @hookimpl
        def shiftbench_register_shifters():
            return [LookAlike, Colours]
    '''))
    out = shiftbench("list", "shifters", "--plugins-dir", str(tmp_path))
    assert out.returncode == 0, out.stderr
    assert "is not a plain ASCII identifier" in out.stdout and "\\u043e" in out.stdout
    assert "description of shifter 'colours' holds control characters" in out.stdout
    assert "\x1b" not in out.stdout


def test_the_guides_velocity_type_plugin_passes_check_plugin(tmp_path):
    """The guide's example of a shifter that enters the velocity, as a file: check-plugin
    passes it (a third-party velocity-type plugin gets the built-in's checks)."""
    text = GUIDE.read_text()
    block = text[text.index("### A shifter that enters the velocity"):]
    source = re.search(r"```python\n(.*?)```", block, re.S).group(1)
    (tmp_path / "consistent_fickian.py").write_text(source)
    out = shiftbench("check-plugin", "consistent_fickian", "--plugins-dir", str(tmp_path))
    assert out.returncode == 0, out.stdout + out.stderr
    assert "0 failed" in out.stdout and "PASS  case_steps" in out.stdout
