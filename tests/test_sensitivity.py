"""The droplet's sensitivity summary (cases/oscillating_droplet/sensitivity.py): one row per
choice and method, read from each profile's report tables, the change from the base profile."""
import pandas as pd
import pytest

from shiftbench_cases.oscillating_droplet import sensitivity


def _profile(folder, axis_b, energy, share):
    """A profile's tables as a report leaves them: accuracy.csv and the time series."""
    (folder / "report").mkdir(parents=True)
    rows = []
    for label, b, e in (("no_shifting", 0.05, -0.02), ("delta_plus", 0.03, energy[1]),
                        (label_of(folder), axis_b, energy[0])):
        rows.append({"run_id": f"r_{label}", "label": label, "shifter": label.split("[")[0],
                     "dx": 0.02, "status": "completed", "axis_error_b@15.687": b,
                     "mechanical_energy_error@20": e, "relative_cpu": 1.0})
    pd.DataFrame(rows).to_csv(folder / "report" / "accuracy.csv", index=False)
    ts = pd.DataFrame([{"run_id": f"r_{label}", "dx": 0.02, "repeat": 0, "t": t,
                        "shift_system_fraction_mean": share / 2, "shift_system_fraction_max": share,
                        "a_sph": 1.02 * 1.01, "b_sph": 0.98 * 1.01, "a_exact": 1.02, "b_exact": 0.98}
                       for t in (0.0, 0.5, 1.5, 15.7) for label in ("no_shifting", "delta_plus", label_of(folder))])
    ts.to_parquet(folder / "timeseries.parquet")
    pd.DataFrame(rows).to_parquet(folder / "summary.parquet")


def label_of(folder):
    return "lniips" if folder.name == "base" else "lniips[surface_detector=lambda]"


def test_the_summary_reads_each_profiles_methods_and_the_change(tmp_path):
    _profile(tmp_path / "base", 0.09, (-0.04, -0.05), 0.3)
    _profile(tmp_path / "lambda_detector", 0.06, (-0.03, -0.05), 0.2)
    frame = sensitivity.write([tmp_path / "base", tmp_path / "lambda_detector"], tmp_path / "out")
    lam = frame[(frame["choice"] == "lambda_detector") & (frame["method"] == "lniips")].iloc[0]
    assert lam["label"] == "lniips[surface_detector=lambda]"  # the profile's only variant
    assert lam["axis_error_b@15.687_change"] == pytest.approx(0.06 - 0.09)
    assert lam["less_dissipation"] == pytest.approx(1 - 0.03 / 0.05)
    assert lam["system_share_max"] == pytest.approx(0.2)
    assert lam["axis_error_area_part@15.687"] == pytest.approx(0.01)  # inflated 1 % at its shape
    assert lam["axis_error_a_shape@15.687"] == pytest.approx(0.0, abs=1e-12)
    assert (tmp_path / "out" / "sensitivity_axis_error_b_at_15_687.png").exists()
    assert "lambda_detector" in (tmp_path / "out" / "sensitivity.md").read_text()


def test_a_kept_table_fills_the_choices_no_folder_gives(tmp_path):
    """--keep: the earlier table's other choices join, named as kept; the change is taken
    against the base that a folder gives (here: new), never the kept row of the same choice."""
    _profile(tmp_path / "base", 0.09, (-0.04, -0.05), 0.3)
    _profile(tmp_path / "lambda_detector", 0.06, (-0.03, -0.05), 0.2)
    first = sensitivity.write([tmp_path / "base", tmp_path / "lambda_detector"], tmp_path / "one")
    kept = first.assign(choice=first["choice"].replace({"lambda_detector": "monaghan"}))
    kept.to_csv(tmp_path / "kept.csv", index=False)
    _profile(tmp_path / "new" / "base", 0.08, (-0.04, -0.05), 0.3)
    frame = sensitivity.write([tmp_path / "new" / "base"], tmp_path / "two", tmp_path / "kept.csv")
    assert sorted(set(frame["choice"])) == ["base", "monaghan"]
    mon = frame[(frame["choice"] == "monaghan") & (frame["method"] == "lniips")].iloc[0]
    assert mon["source"].startswith("kept") and mon["axis_error_b@15.687_change"] == \
        pytest.approx(0.06 - 0.08)
    assert frame.loc[frame["choice"] == "base", "source"].str.endswith("base").all()
    assert "the rows of monaghan are those of the earlier table" in \
        (tmp_path / "two" / "sensitivity.md").read_text()
