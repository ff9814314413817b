"""Suites (TOML run files, resume, --force) and reports built from the tables alone."""
import json
import re

import numpy as np
import pandas as pd

import pytest

from shiftbench import suite
from shiftbench.api import ParameterError

from command import shiftbench

TINY = """
name = "tiny"
case = "oscillating_droplet"
shifters = ["no_shifting", "delta_plus"]
repeat = 2
threads = 1
default_profile = "tiny"
[profiles.tiny]
case = { dx = 0.1, t_end = 0.2 }
[params]
delta_plus = { max_shift = 0.01 }
"""



def test_builtin_table2_suite_plans_interleaved_runs(registry):
    spec = suite.load("table2", registry)
    runs, settings = suite.plan(spec, registry, "paper")
    assert settings["repeat"] == 3 and runs[0].case_params == {"dx": 0.01, "t_end": 20.0}
    assert [r.shifter for r in runs[:7]] == ["no_shifting", "delta_plus", "niips", "lniips",
                                             "lniips", "lniips", "lniips"]  # and 3 variants
    assert [r.repeat for r in runs] == [0] * 7 + [1] * 7 + [2] * 7
    quick, settings = suite.plan(spec, registry, "quick")
    assert quick[0].case_params["dx"] == 0.05 and settings["repeat"] == 2


def test_bad_suites_are_clear_errors(tmp_path, registry):
    known = ", ".join(suite.builtin_names(registry))  # the registry's, not a list kept here
    with pytest.raises(ParameterError, match=re.escape(f"unknown suite 'nope' (known: {known}")):
        suite.load("nope", registry)
    assert "table2" in known and "dam_break" in known
    bad = tmp_path / "bad.toml"
    bad.write_text('case = "oscillating_droplet"\nshifters = ["no_shifting"]\nrepet = 2\n')
    with pytest.raises(ParameterError, match="unknown key 'repet'"):
        suite.load(str(bad), registry)
    bad.write_text('case = "oscillating_droplet"\nshifters = ["magic"]\n')
    with pytest.raises(ParameterError, match="unknown shifter 'magic'"):
        suite.plan(suite.load(str(bad), registry), registry)
    bad.write_text('case = "oscillating_droplet"\nshifters = ["lniips[free_surface=band"]\n')
    with pytest.raises(ParameterError, match="must end with ']'"):
        suite.plan(suite.load(str(bad), registry), registry)
    bad.write_text('case = "oscillating_droplet"\nshifters = ["lniips[free_surface=sideways]"]\n')
    with pytest.raises(ParameterError, match="lniips.free_surface' must be one of"):
        suite.plan(suite.load(str(bad), registry), registry)


def test_suite_resumes_and_reports(tmp_path):
    run_file = tmp_path / "tiny.toml"
    run_file.write_text(TINY)
    out = tmp_path / "res"
    first = shiftbench("suite", "--config", str(run_file), "--output", str(out))
    assert first.returncode == 0, first.stderr
    assert "4 run(s) done, 0 kept" in first.stdout
    sm = pd.read_parquet(out / "summary.parquet")
    assert sorted(sm.shifter) == ["delta_plus", "delta_plus", "no_shifting", "no_shifting"]
    again = shiftbench("suite", str(run_file), "--output", str(out), "--shifter", "no_shifting",
                       "--shifter", "lniips", "--no-report")
    # the cell of each repetition lacks lniips: it is rerun whole, the baseline with it
    assert "4 run(s) done, 0 kept" in again.stdout, again.stdout
    forced = shiftbench("suite", str(run_file), "--output", str(out), "--force", "--repeat", "1",
                        "--no-report")
    assert "2 run(s) done, 0 kept" in forced.stdout
    report = out / "report"
    for name in ("relative_cpu.md", "relative_cpu.csv", "accuracy.md", "accuracy.csv", "index.md",
                 "timeseries_semi_axes.png", "timeseries_energies.png",
                 "timeseries_mechanical_energy_error.png", "timeseries_shifted_particles.png",
                 "particles_t0.2_dx0.1.png"):
        assert (report / name).exists(), name
    assert not list(report.glob("*.pdf"))  # vector files only when asked for (--pdf)
    # the runs end before the instants the droplet's table reads, and the report says so
    assert "before the instant(s) the table reads (15.687 s, 20 s)" in (
        report / "accuracy.md").read_text()
    index = (report / "index.md").read_text()
    assert str(tmp_path) not in index and "cores" in index
    t2 = pd.read_csv(report / "relative_cpu.csv")
    assert t2.loc[t2.label == "no_shifting", "relative_cpu"].item() == pytest.approx(1.0)
    assert "delta_plus[max_shift=0.01]" in set(t2.label)
    # the report is rebuilt from the tables alone, into another folder
    rebuilt = shiftbench("report", str(out), "--output", str(tmp_path / "rep2"), "--pdf")
    assert rebuilt.returncode == 0, rebuilt.stderr
    pngs = {p.stem for p in (tmp_path / "rep2").glob("*.png")}
    assert pngs and pngs == {p.stem for p in (tmp_path / "rep2").glob("*.pdf")}
    page = (tmp_path / "rep2" / "index.html").read_text()
    assert 'href="timeseries_energies.pdf"' in page and 'href="timeseries_energies.png"' in page
    acc = pd.read_csv(tmp_path / "rep2" / "accuracy.csv")
    assert set(acc.label) == {"no_shifting", "delta_plus[max_shift=0.01]", "lniips"}
    assert shiftbench("report", str(tmp_path)).returncode == 2
    assert shiftbench("suite").returncode == 2


def test_list_valued_case_parameters_sweep(registry):
    assert suite.sweep({"dx": [0.04, 0.02], "t_end": 1.0}) == [
        {"dx": 0.04, "t_end": 1.0}, {"dx": 0.02, "t_end": 1.0}]
    with pytest.raises(ParameterError, match="'dx' has an empty list"):
        suite.sweep({"dx": []})
    runs, settings = suite.plan(suite.load("scaling", registry), registry)
    assert settings["profile"] == "sweep" and len(runs) == 4 * 5
    assert [r.case_params["dx"] for r in runs[::5]] == [0.04, 0.02, 0.01, 0.005]
    assert [r.shifter for r in runs[:5]] == ["no_shifting", "delta_plus", "niips", "lniips",
                                            "ips_diagonal"]


SWEEP = """
name = "tiny-sweep"
case = "oscillating_droplet"
shifters = ["no_shifting"]
threads = 1
[profiles.tiny]
case = { dx = [0.1, 0.08, 0.06], t_end = 0.05 }
"""


def test_sweep_report_has_the_scaling_table(tmp_path):
    run_file = tmp_path / "sweep.toml"
    run_file.write_text(SWEEP)
    out = tmp_path / "res"
    res = shiftbench("suite", str(run_file), "--profile", "tiny", "--output", str(out))
    assert res.returncode == 0, res.stderr
    scal = pd.read_csv(out / "report" / "scaling.csv")
    assert list(scal.label) == ["no_shifting"] * 3
    assert scal.n_particles.is_monotonic_increasing and scal.n_particles.nunique() == 3
    assert (scal.ms_per_step > 0).all() and scal.exponent.notna().all()
    assert (out / "report" / "cost_per_step_vs_particles.png").exists()
    assert "[Scaling](scaling.md)" in (out / "report" / "index.md").read_text()


CASE_SWEEP = """
name = "a0-sweep"
case = "elliptical_drop"
shifters = ["no_shifting", "delta_plus"]
baseline = "no_shifting"
threads = 1
[profiles.tiny]
case = { dx = 0.1, t_end = 0.002, A0 = [50.0, 100.0] }
"""


def test_a_sweep_over_a_case_parameter_is_one_part_per_value(tmp_path):
    """Runs that differ in A0 are different physics: each value is its own part of the
    report (tables, baseline, scorecard rank), never one median over both."""
    run_file = tmp_path / "sweep.toml"
    run_file.write_text(CASE_SWEEP)
    out = tmp_path / "res"
    res = shiftbench("suite", str(run_file), "--profile", "tiny", "--output", str(out),
                     "--no-figures")
    assert res.returncode == 0, res.stderr
    card = pd.read_csv(out / "report" / "scorecard.csv")
    parts = ["elliptical_drop[A0=50]", "elliptical_drop[A0=100]"]
    assert sorted(set(card["case"])) == sorted(parts)
    assert card.groupby("case")["label"].apply(sorted).tolist() == [["delta_plus", "no_shifting"]] * 2
    values = card.set_index(["case", "label"])["value"]
    assert values[parts[0], "delta_plus"] != values[parts[1], "delta_plus"]
    for folder in ("elliptical_drop_A0_50", "elliptical_drop_A0_100"):
        acc = pd.read_csv(out / "report" / folder / "accuracy.csv")
        assert sorted(acc["label"]) == ["delta_plus", "no_shifting"]  # one run each
        rel = pd.read_csv(out / "report" / folder / "relative_cpu.csv").set_index("label")
        assert rel.loc["no_shifting", "relative_cpu"] == pytest.approx(1.0)
    assert "## elliptical_drop\\[A0=100\\]" in (out / "report" / "index.md").read_text()


VARIANTS = """
name = "variants"
case = "oscillating_droplet"
shifters = ["lniips", "lniips[free_surface=band]", "lniips[free_surface=literal,cap=0.1]"]
threads = 1
[profiles.tiny]
case = { dx = 0.1, t_end = 0.1 }
[params]
lniips = { cg_rtol = 1e-5 }
"""


def test_variants_of_one_method_side_by_side(tmp_path, registry):
    run_file = tmp_path / "variants.toml"
    run_file.write_text(VARIANTS)
    runs, _ = suite.plan(suite.load(str(run_file), registry), registry, "tiny")
    assert [r.shifter for r in runs] == ["lniips"] * 3
    assert runs[1].shifter_params == {"cg_rtol": 1e-5, "free_surface": "band"}
    out = tmp_path / "res"
    res = shiftbench("suite", str(run_file), "--profile", "tiny", "--output", str(out),
                     "--baseline", "lniips[cg_rtol=1e-05]", "--no-figures")
    assert res.returncode == 0, res.stderr
    sm = pd.read_parquet(out / "summary.parquet")
    assert sm.label.tolist() == ["lniips[cg_rtol=1e-05]", "lniips[cg_rtol=1e-05,free_surface=band]",
                                 "lniips[cap=0.1,cg_rtol=1e-05,free_surface=literal]"]
    params = [json.loads(p)["shifter"] for p in sm.params]
    assert [p["free_surface"] for p in params] == ["literal", "band", "literal"]  # the paper's default
    acc = pd.read_csv(out / "report" / "accuracy.csv")
    assert acc.label.tolist() == sm.label.tolist()
    rel = pd.read_csv(out / "report" / "relative_cpu.csv")
    assert rel.set_index("label").loc["lniips[cg_rtol=1e-05]", "relative_cpu"] == pytest.approx(1.0)


def test_suite_all_plans_every_cases_default_suite(registry):
    runs, settings = suite.plan_all(registry, "quick")
    assert {r.case for r in runs} == {"oscillating_droplet", "elliptical_drop", "taylor_green",
                                      "hydrostatic_tank", "dam_break", "moving_square",
                                      "impinging_jet"}
    assert settings["baseline"] == "no_shifting"
    drop = [r for r in runs if r.case == "elliptical_drop"]
    assert sorted({r.case_params["dx"] for r in drop}) == [0.025, 0.05]
    assert drop[0].sample_dt == 2e-4  # the case's own sampling interval


@pytest.mark.parametrize("text,message", [
    ('case = "oscillating_droplet"\nshifters = ["no_shifting"]\nrepet = 2\n',
     "unknown key 'repet'; did you mean 'repeat'?"),
    ('case = "oscillating_droplet"\nshifters = ["delta_plus"]\n[params]\ndelta_plsu = { R = 1 }\n',
     "[params.delta_plsu] names no shifter of the suite; did you mean 'delta_plus'?"),
    ('case = "oscillating_droplet"\nshifters = "lniips"\n', "'shifters' must be array"),
    ('case = "oscillating_droplet"\nshifters = []\n', "should be non-empty"),
    ('case = "oscillating_droplet"\nshifters = ["lniips"]\nrepeat = 0\n', "less than the minimum of 1"),
    ('case = "oscillating_droplet"\nshifters = ["lniips"]\n[profiles.q]\ncase = {}\nrepat = 1\n',
     "unknown key 'repat' in 'profiles.q'; did you mean 'repeat'?"),
    ('shifters = ["lniips"]\n', "needs 'case'"),
])
def test_suite_files_are_validated_before_anything_runs(tmp_path, registry, text, message):
    path = tmp_path / "s.toml"
    path.write_text(text)
    with pytest.raises(ParameterError) as err:
        suite.plan(suite.load(str(path), registry), registry)
    assert message in str(err.value) and "\n" not in str(err.value)


def test_suite_file_not_utf8_and_absurd_sweeps(tmp_path, registry):
    path = tmp_path / "s.toml"
    path.write_bytes(b'case = "oscillating_droplet"\nshifters = ["no_shifting"]\n# \xff\xfe\n')
    with pytest.raises(ParameterError, match="is not UTF-8 text"):
        suite.load(str(path), registry)
    dxs = ", ".join(f"{0.05 - 1e-5 * k:.5f}" for k in range(501))
    path.write_text(f'case = "oscillating_droplet"\nshifters = ["no_shifting"]\n'
                    f'[params]\ncase = {{ dx = [{dxs}] }}\n')
    with pytest.raises(ParameterError, match="the suite has 501 runs .*--allow-many"):
        suite.plan(suite.load(str(path), registry), registry)  # before any spec is built
    runs, _ = suite.plan(suite.load(str(path), registry), registry, allow_many=True)
    with pytest.raises(ParameterError, match="the suite has 501 runs .*--allow-many"):
        suite.check_size(runs, allow_many=False)
    suite.check_size(runs, allow_many=True)


def test_a_method_without_its_ratio_is_told_why(tmp_path):
    """A baseline from another command gives no ratio (CPU times of two invocations are not
    comparable); the report names the method and the reason instead of leaving a gap."""
    out = tmp_path / "res"
    for shifter in ("no_shifting", "delta_plus"):
        run = shiftbench("run", "oscillating_droplet", "--dx", "0.1", "--t-end", "0.05",
                         "--shifter", shifter, "--threads", "1", "--quiet", "--output", str(out))
        assert run.returncode == 0, run.stderr
    rep = shiftbench("report", str(out), "--baseline", "no_shifting", "--no-figures")
    assert rep.returncode == 0, rep.stderr
    text = (out / "report" / "relative_cpu.md").read_text()
    assert "`delta_plus` at dx = 0.1: its baseline ran in another invocation" in text, text
    assert "rerun the cell" in text
    # --no-figures: the tables and both pages, not one figure
    assert not list((out / "report").rglob("*.png")) and "<img" not in (
        out / "report" / "index.html").read_text()
    assert {"accuracy.csv", "scorecard.md", "index.md"} <= {p.name for p in (out / "report").iterdir()}
    both = shiftbench("report", str(out), "--pdf", "--no-figures")
    assert both.returncode == 2 and both.stderr.count("\n") == 1 and "--no-figures" in both.stderr


def test_a_reading_over_the_run_is_its_rms_or_its_largest_magnitude():
    """Reading(over=rms|max): the time-weighted RMS or the largest |value| from the start to
    the instant (the end for None); NaN when the run did not get there; a wrong word is an
    error naming the choices."""
    from shiftbench.api import Reading
    from shiftbench.report import reading_value
    t = np.concatenate([np.linspace(0.0, 2.0, 401), [2.0 + 1e-3]])  # uneven last step
    run = pd.DataFrame({"t": t, "e": np.sin(np.pi * t) * 0.1})
    rms = reading_value(run, Reading("e", 2.0, over="rms"), completed=True)
    assert rms == pytest.approx(0.1 / np.sqrt(2.0), rel=1e-4)
    assert reading_value(run, Reading("e", 0.5, over="max"), True) == pytest.approx(0.1)
    assert reading_value(run, Reading("e", 0.25, over="max"), True) == pytest.approx(
        0.1 * np.sin(np.pi / 4), rel=1e-6)
    assert np.isnan(reading_value(run, Reading("e", 3.0, over="rms"), True))  # not reached
    assert np.isnan(reading_value(run, Reading("e", None, over="rms"), completed=False))
    assert Reading("e", 20.0, over="rms").key == "e_rms@20"
    assert Reading("e", 20.0, over="max").label == "e max |.| to 20 s"
    with pytest.raises(ValueError, match="expected one of instant, rms, max"):
        Reading("e", 1.0, over="mean")


def test_the_droplets_claims_table_follows_the_measured_values():
    """The claims ledger is computed from the accuracy table and the time series: the paper's
    own values give 'reproduced' everywhere, a halved or sign-flipped value does not, a
    method that did not run gives 'not measured'; the finest dx stands in for 0.01."""
    from shiftbench_cases.oscillating_droplet import claims

    def tables(dx, a=0.022, b=0.024, e_l=-0.057, e_x=-0.1, share=0.05, cpu_l=1.36):
        acc = pd.DataFrame([
            {"label": "lniips", "dx": dx, "status": "completed", "axis_error_a@15.687": a,
             "axis_error_b@15.687": b, "mechanical_energy_error@20": e_l, "relative_cpu": cpu_l},
            {"label": "delta_plus", "dx": dx, "status": "completed",
             "mechanical_energy_error@20": e_x, "relative_cpu": 1.10}])
        ts = pd.DataFrame({"label": "lniips", "dx": dx, "repeat": 0, "t": [0.0, 0.1, 0.2],
                           "shift_system_fraction_mean": [0.0, 0.02, 0.03],
                           "shift_system_fraction_max": [0.0, share, 0.01]})
        return claims.ledger(acc, ts)

    paper, dx = tables(0.01)
    verdicts = dict(zip(paper["claim"], paper["verdict"]))
    more = "43 % more dissipation than Explicit at tU/R = 20: |E_L| / |E_X| - 1"
    assert verdicts.pop(more) == "not reproduced"  # the two readings exclude each other
    assert dx == 0.01 and set(verdicts.values()) == {"reproduced"}, paper  # 1 - 0.057/0.1 = 0.43
    worse, dx = tables(0.02, b=0.012, e_l=-0.143, share=0.08, cpu_l=1.50)
    assert dx == 0.02
    got = dict(zip(worse["claim"], worse["verdict"]))
    assert got["semi-minor axis error at tU/R = 15.687 (L-NIIPS)"] == "not reproduced"
    assert got["43 % less dissipation than Explicit at tU/R = 20: 1 - |E_L| / |E_X|"] == "not reproduced"
    assert got["43 % more dissipation than Explicit at tU/R = 20: |E_L| / |E_X| - 1"] == "reproduced"
    assert got["under 7 % of the particles in the linear system in every step (Fig. 6)"] == "not reproduced"
    assert got["relative CPU of L-NIIPS (Table II)"] == "not reproduced"
    assert got["relative CPU of Explicit (Table II)"] == "reproduced"
    acc = pd.DataFrame([{"label": "lniips", "dx": 0.05, "status": "completed"}])
    alone, _ = claims.ledger(acc, pd.DataFrame({"label": [], "dx": [], "repeat": [], "t": []}))
    assert set(alone["verdict"]) == {"not measured"}
    # a sensitivity profile's only variant of the method stands for it
    acc = pd.DataFrame([{"label": "lniips[surface_detector=lambda]", "shifter": "lniips",
                         "dx": 0.02, "status": "completed", "axis_error_a@15.687": 0.022}])
    variant, _ = claims.ledger(acc, pd.DataFrame({"label": [], "dx": [], "repeat": [], "t": []}))
    assert variant.attrs["implicit"] == "lniips[surface_detector=lambda]"
    assert variant["verdict"].iloc[0] == "reproduced"
    # CPU times of a busy machine: the cost claims get no verdict, the errors keep theirs
    acc = pd.DataFrame([{"label": m, "dx": 0.01, "status": "completed", "machine_busy": True,
                         "axis_error_a@15.687": 0.022, "relative_cpu": cpu}
                        for m, cpu in (("lniips", 1.36), ("delta_plus", 1.10))])
    busy, _ = claims.ledger(acc, pd.DataFrame({"label": [], "dx": [], "repeat": [], "t": []}))
    got = dict(zip(busy["claim"], busy["verdict"]))
    assert got["relative CPU of L-NIIPS (Table II)"] == claims.BUSY
    assert got["semi-major axis error at tU/R = 15.687 (L-NIIPS)"] == "reproduced"


def test_a_profile_sets_its_own_parameters_over_the_suites():
    """A profile's `params` override the suite's [params] for that profile only: the
    droplet's sensitivity suite changes one choice per profile and nothing else."""
    from shiftbench.registry import load
    registry = load()
    spec = suite.load("sensitivity", registry)
    base, _ = suite.plan(spec, registry, profile="base")
    half, _ = suite.plan(spec, registry, profile="delta_half")
    taylor, _ = suite.plan(spec, registry, profile="taylor")
    assert {s.shifter for s in base} == {"no_shifting", "delta_plus", "lniips"}
    assert all(s.solver_params.get("delta") == 0.05 for s in half)
    assert all("delta" not in s.solver_params for s in base)
    by = {s.shifter: s.shifter_params for s in taylor}
    assert by["lniips"]["taylor_correction"] is True and by["delta_plus"]["taylor_correction"] is True
    assert all(s.shifter_params == {} for s in base)
    for name in spec["profiles"]:  # every profile plans: names and values are valid
        suite.plan(spec, registry, profile=name, any_kernel=True)
    with pytest.raises(ParameterError, match="set SHIFTBENCH_KERNEL=quintic_spline"):
        suite.plan(spec, registry, profile="quintic_spline")  # it needs another kernel


def test_list_suites_gives_each_profiles_runs_and_a_time():
    """`shiftbench list suites`: every suite file of every case, per profile its run count
    (what plan gives) and a time from the particle-steps; a longer profile is longer."""
    from shiftbench.registry import load
    registry = load()
    rows = {r["name"]: r for r in suite.overview(registry)}
    assert set(rows) == set(suite.suite_files(registry))
    table2 = suite.load("table2", registry)
    for profile in ("quick", "paper"):
        specs, _ = suite.plan(table2, registry, profile=profile)
        assert rows["table2"]["profiles"][profile]["runs"] == len(specs)
    paper, quick = (rows["table2"]["profiles"][p]["particle_steps"] for p in ("paper", "quick"))
    assert paper > 50 * quick  # dx 0.01 against 0.05: 25x the particles, 5x the steps
    out = shiftbench("list", "suites")
    assert out.returncode == 0, out.stderr
    assert f"quick (default): {rows['table2']['profiles']['quick']['runs']} run(s)" in out.stdout
    assert all(f"  {name}  [" in out.stdout for name in rows)
