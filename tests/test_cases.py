"""Cases as first-class plugins: a case written outside the repository gets runs, reports and
conformance checks like a built-in; the elliptical drop against its exact solution."""
import re
import textwrap

import numpy as np
import pandas as pd
import pytest

from shiftbench.simulation import Simulation
from shiftbench.spec import RunSpec, build_components
from shiftbench_cases.elliptical_drop import EllipticalDrop

from test_plugins import fake_distribution, shiftbench

#: only build(), measure() and its parameters: a square patch of fluid at rest
PATCH_AT_REST = textwrap.dedent('''
    import numpy as np
    from shiftbench import Case, Parameter, ParticleState, hookimpl

    class PatchAtRest(Case):
        name = "patch_at_rest"
        description = "a square patch of fluid at rest (third-party example)"
        parameters = {
            "dx": Parameter(0.1, "m", "spacing", low=0.0, low_open=True),
            "t_end": Parameter(0.05, "s", "end time", low=0.0, low_open=True),
            "c0": Parameter(10.0, "m/s", "speed of sound", low=0.0, low_open=True),
            "rho0": Parameter(1000.0, "kg/m^3", "density", low=0.0, low_open=True),
            "U": Parameter(1.0, "m/s", "reference velocity", low=0.0, low_open=True),
        }

        def build(self, eos):
            s = (np.arange(12) + 0.5) * self.dx
            x, y = np.meshgrid(s, s)
            data = np.zeros((5, x.size))
            data[0], data[1], data[4] = x.ravel(), y.ravel(), self.rho0
            return ParticleState(data, np.full(x.size, self.rho0 * self.dx ** 2))

        def measure(self, state, t, ctx):
            speed = np.hypot(state.data[2], state.data[3])
            return {"max_speed": float(speed.max()), "mean_density": float(state.data[4].mean())}

    @hookimpl
    def shiftbench_register_cases():
        return [PatchAtRest]
''')


def _run_and_report(tmp_path, **where):
    out = tmp_path / "res"
    run = shiftbench("run", "patch_at_rest", "--shifter", "no_shifting", "--shifter", "delta_plus",
                     "--output", str(out), "--threads", "1", **where)
    assert run.returncode == 0, run.stderr
    # the run line quotes the case's own metrics at the end of the run
    assert re.search(r"max_speed @ t = 0.05 s: [0-9.e-]+", run.stdout), run.stdout
    rep = shiftbench("report", str(out), **where)
    assert rep.returncode == 0, rep.stderr
    report = out / "report"
    acc = pd.read_csv(report / "accuracy.csv")
    assert acc.label.tolist() == ["no_shifting", "delta_plus"]
    assert acc["max_speed"].notna().all() and (acc["max_speed"] < 0.5).all()
    assert (report / "timeseries_max_speed.png").exists()
    assert (report / "timeseries_mean_density.png").exists()
    assert (report / "particles_t0.05_dx0.1.png").exists()
    return out


@pytest.mark.parametrize("how", ["plugins-dir", "installed"])
def test_case_from_outside_the_repository_runs_and_reports(tmp_path, how):
    if how == "plugins-dir":
        folder = tmp_path / "plugins"
        folder.mkdir()
        (folder / "patch_case.py").write_text(PATCH_AT_REST)
        where = {}
        args = ("--plugins-dir", str(folder))
        check = shiftbench("check-plugin", "patch_at_rest", *args)
        out = tmp_path / "res"
        run = shiftbench("run", "patch_at_rest", "--shifter", "no_shifting", "--shifter",
                         "delta_plus", "--output", str(out), "--threads", "1", *args)
        assert run.returncode == 0, run.stderr
        rep = shiftbench("report", str(out), *args)
        assert rep.returncode == 0, rep.stderr
        assert (out / "report" / "timeseries_max_speed.png").exists()
        # made where the case is not registered: reported plainly, still no error
        plain = shiftbench("report", str(out), "--output", str(tmp_path / "plain"))
        assert plain.returncode == 0, plain.stderr
        assert "not registered" in (tmp_path / "plain" / "accuracy.md").read_text()
    else:
        fake_distribution(tmp_path, "shiftbench-patch", "shiftbench_patch", PATCH_AT_REST, "patch")
        where = {"path": tmp_path}
        check = shiftbench("check-plugin", "patch_at_rest", **where)
        listed = shiftbench("list", "cases", **where)
        assert re.search(r"patch_at_rest\s+\[shiftbench-patch 0\.3\]", listed.stdout)
        _run_and_report(tmp_path, **where)
    assert check.returncode == 0, check.stdout + check.stderr
    assert "4 passed, 0 failed" in check.stdout


def test_case_checks_catch_a_broken_case(tmp_path):
    broken = PATCH_AT_REST.replace('"mean_density": float(state.data[4].mean())',
                                   '"mean_density": float("nan")')
    (tmp_path / "bad_case.py").write_text(broken)
    out = shiftbench("check-plugin", "patch_at_rest", "--plugins-dir", str(tmp_path))
    assert out.returncode == 1
    assert re.search(r"FAIL\s+case_measures\s+'mean_density' = nan at t = 0", out.stdout)


def test_elliptical_drop_exact_solution_conserves_kinetic_energy():
    """The exact inviscid flow does no work at a free surface: E_k stays rho0 pi A0^2 R^4 / 4."""
    case = EllipticalDrop()
    e0 = np.pi * 100.0 ** 2 / 4.0
    for t in np.linspace(0.0, 0.0076, 9):
        A, minor, major = case.exact(t)
        assert minor * major == pytest.approx(1.0, rel=1e-10)  # the area is conserved
        assert case.exact_kinetic_energy(t) == pytest.approx(e0, rel=1e-9)
    _, minor, major = case.exact(0.0076)
    # an independent integration: classical RK4 with 7600 steps of the same ODE
    A, a, dt = 100.0, 1.0, 1e-6
    f = lambda A, a: (A * A * (a ** 4 - 1) / (a ** 4 + 1), -a * A)  # noqa: E731
    for _ in range(7600):
        k1 = f(A, a)
        k2 = f(A + dt / 2 * k1[0], a + dt / 2 * k1[1])
        k3 = f(A + dt / 2 * k2[0], a + dt / 2 * k2[1])
        k4 = f(A + dt * k3[0], a + dt * k3[1])
        A += dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        a += dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    assert major == pytest.approx(1.0 / a, rel=1e-9) and minor == pytest.approx(a, rel=1e-9)


@pytest.mark.slow
def test_elliptical_drop_against_the_exact_solution(registry):
    """PySPH's setup: semi-major axis at t_end within 1 % and particle volume within 0.5 %
    at dx = 0.05 and 0.025; the kinetic-energy loss (viscous) shrinks with dx. Without
    shifting the particles stay in lattice rows and the semi-minor axis is about 5 % off at
    every dx; delta_plus shifting brings it below 2 %."""
    rows = {}
    for dx, shifter in ((0.05, "no_shifting"), (0.025, "no_shifting"), (0.05, "delta_plus")):
        sim = Simulation(*build_components(
            registry, RunSpec("elliptical_drop", shifter, case_params={"dx": dx})))
        sim.advance_to(sim.case.t_end)
        row = rows[dx, shifter] = sim.case.measure(sim.state, sim.t, sim.measure_context())
        assert row["axis_error_major"] < 0.01, row
        assert abs(row["volume_error"]) < 0.005, row
    assert (abs(rows[0.025, "no_shifting"]["kinetic_energy_error"])
            < abs(rows[0.05, "no_shifting"]["kinetic_energy_error"]))
    assert rows[0.05, "no_shifting"]["axis_error_minor"] > 0.03
    assert rows[0.05, "delta_plus"]["axis_error_minor"] < 0.02


def test_the_droplets_axis_error_splits_into_area_and_shape(registry):
    """The droplet's axis error in two factors, 1 + e = (1 + e_shape)(1 + e_area): inflating
    the drop by 3 % in area at its shape changes the area part by that (sqrt(1.03)) and the
    shape parts not at all; stretching it 2 % along x at its area changes the shape parts
    only (a_sph by 1.02, b_sph by 1 / 1.02)."""
    import math
    from shiftbench.api import MeasureContext
    case, solver, _ = build_components(registry, RunSpec("oscillating_droplet", "no_shifting",
                                                         case_params={"dx": 0.05}))
    eos = solver.equation_of_state(case)
    base = case.build(eos)
    ref = case.measure(base, 0.0, MeasureContext(eos, {}))
    scale0 = math.sqrt(ref["a_sph"] * ref["b_sph"] / (ref["a_exact"] * ref["b_exact"]))
    shape0 = ref["a_sph"] / (scale0 * ref["a_exact"])
    for stretch, grow in ((1.0, 1.03), (1.02, 1.0)):
        state = base.copy()
        state.data[0] *= stretch * math.sqrt(grow)
        state.data[1] *= math.sqrt(grow) / stretch
        got = case.measure(state, 0.0, MeasureContext(eos, {}))
        assert got["axis_error_area_part"] == pytest.approx(abs(scale0 * math.sqrt(grow) - 1.0),
                                                            abs=1e-12)
        assert got["axis_error_a_shape"] == pytest.approx(abs(shape0 * stretch - 1.0), abs=1e-12)


@pytest.mark.parametrize("start", ["consistent", "zero"])
def test_the_droplet_starts_from_the_pressure_it_is_asked_for(registry, start):
    """initial_pressure: the consistent field p = P0 (1 - r^2/R^2), P0 = rho0 (A0^2 + Omega^2)
    R^2 / 2 (1000 Pa at the defaults) read back through the equation of state at every
    particle, or p = 0 and rho = rho0 everywhere."""
    case, solver, _ = build_components(registry, RunSpec(
        "oscillating_droplet", "no_shifting", case_params={"dx": 0.05, "initial_pressure": start}))
    eos = solver.equation_of_state(case)
    state = case.build(eos)
    r2 = state.data[0] ** 2 + state.data[1] ** 2
    p0 = {"consistent": 1000.0, "zero": 0.0}[start]
    assert np.allclose(eos.pressure(state.data[4]), p0 * (1.0 - r2), rtol=1e-9, atol=1e-9)
    assert (state.data[4] > 1000.0).all() if start == "consistent" else (state.data[4] == 1000.0).all()
