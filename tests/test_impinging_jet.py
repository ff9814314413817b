"""The impinging jet: the free-streamline profile checked against the momentum balance, and
a coarse jet that must reproduce the exact statements it can at B/dx = 10."""
import math

import numpy as np
import pytest
from scipy.integrate import quad

from shiftbench.simulation import Simulation
from shiftbench.spec import RunSpec, build_components
from shiftbench_cases.impinging_jet.free_streamline import (plate_position, plate_speed,
                                                            pressure_coefficient)


@pytest.mark.parametrize("B", [1.0, 0.37])
def test_plate_pressure_integrates_to_the_momentum_balance(B):
    """int Cp dx over the plate = 2 B, i.e. the plate force rho U^2 B, to 1e-6."""
    half, err = quad(lambda x: float(pressure_coefficient(x, B)), 0.0, np.inf,
                     epsabs=1e-12, epsrel=1e-12, limit=400)
    assert err < 1e-9 * B
    assert abs(2.0 * half / (2.0 * B) - 1.0) < 1e-6


def test_profile_inverts_the_hodograph_relation():
    """Cp(x(s)) = 1 - s^2, the stagnation point Cp = 1, Cp even in x, the speed odd."""
    s = np.linspace(0.0, 0.999, 200)
    x = plate_position(s, 1.0)
    assert np.allclose(pressure_coefficient(x, 1.0), 1.0 - s * s, atol=1e-12)
    assert pressure_coefficient(0.0, 1.0) == 1.0
    assert np.allclose(pressure_coefficient(-x, 1.0), pressure_coefficient(x, 1.0), atol=0)
    assert np.allclose(plate_speed(-x[1:], 1.0), -s[1:], atol=1e-9)
    # far from the stagnation point the decay is exponential, Cp ~ 4 e^{pi/2} e^{-pi x / B}
    far = 6.0
    assert pressure_coefficient(far, 1.0) == pytest.approx(
        4.0 * math.exp(math.pi / 2) * math.exp(-math.pi * far), rel=1e-6)


@pytest.fixture(scope="module")
def coarse_jet(registry):
    """B/dx = 10 (1,200 particles), no shifting, the default window 3-9 B/U sampled every
    0.05 B/U as the runner does: the last row and the window's stagnation pressures."""
    case, solver, shifter = build_components(registry, RunSpec(
        "impinging_jet", "no_shifting", case_params={"B_over_dx": 10.0}))
    sim = Simulation(case, solver, shifter)
    stagnation = []
    for t in np.arange(0.05, case.t_end + 1e-9, 0.05):
        sim.advance_to(float(t))
        row = case.measure(sim.state, sim.t, sim.measure_context())
        if sim.t >= case.window_start - 1e-9:
            stagnation.append(row["stagnation_pressure"])
    return row, np.array(stagnation)


def test_a_coarse_jet_reaches_the_exact_statements(coarse_jet):
    """The window-mean stagnation pressure within 10 % of rho U^2 / 2, the window-mean plate
    profile within 0.1 of the exact one (L1, in rho U^2 / 2, over |x| <= 3.5 B) and the sheets
    at |x| = 3 B within 15 % of B/2 at the end. The instantaneous values swing by +-70 %
    (acoustic noise with a period near B / c0): only means are tested."""
    row, stagnation = coarse_jet
    assert abs(stagnation.mean() - 1.0) < 0.1, stagnation.mean()
    assert row["plate_pressure_error_l1"] < 0.1, row
    assert abs(row["sheet_thickness"] / row["sheet_thickness_exact"] - 1.0) < 0.15, row


def test_the_plate_force_is_the_momentum_balance(coarse_jet):
    """The window-mean plate force within 5 % of rho U^2 B (measured at B/dx = 10: -0.6 %).
    With the negative pressure kept it was 20-25 % low (the sheets' tension pulled on the
    plate beyond 2.5 B; cases/impinging_jet/README.md)."""
    row, _ = coarse_jet
    assert abs(row["plate_force_error"]) < 0.05, row


def test_the_case_choice_of_negative_pressure_reaches_the_solver(registry):
    """The case declares negative_pressure = clip; the solver applies it unless overridden, and
    the summary says which ran."""
    for override, expected in (({}, "clip"), ({"negative_pressure": "keep"}, "keep")):
        case, solver, shifter = build_components(registry, RunSpec(
            "impinging_jet", "no_shifting", case_params={"B_over_dx": 4.0},
            solver_params=override))
        sim = Simulation(case, solver, shifter)
        assert solver.describe()["negative_pressure"] == expected
        assert (sim.solver._eos.pressure(np.array([0.99 * case.rho0]))[0] < 0) == (expected == "keep")


def test_the_window_mean_counts_each_sample_once_and_only_inside_the_window():
    from shiftbench.probes import WindowMean
    rng = np.random.default_rng(3)
    times = np.arange(0.0, 10.0, 0.5)
    profiles = rng.normal(size=(times.size, 7))
    window = WindowMean(3.0, 9.0, (7,))
    assert window.n == 0 and np.isnan(window.mean).all() and window.mean.shape == (7,)
    for t, p in zip(times, profiles):
        window.add(t, p)
        window.add(t, p + 100.0)  # measure() called again at the same sample: not counted
    inside = (times >= 3.0) & (times <= 9.0)
    assert window.n == inside.sum() == 13
    np.testing.assert_allclose(window.mean, profiles[inside].mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(window.std, profiles[inside].std(axis=0), rtol=1e-9)
    scalar = WindowMean(3.0, 9.0)
    for t, p in zip(times, profiles[:, 0]):
        scalar.add(t, p)
    assert float(scalar.mean) == pytest.approx(profiles[inside, 0].mean(), rel=1e-12)
