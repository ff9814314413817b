"""The plugin API is versioned (issue 40): a name documented by API 0.2 stays, a name of 0.1
that went keeps working with a DeprecationWarning naming its replacement, plugins written
against 0.1 pass check-plugin, and declarations are checked when a plugin is registered."""
import dataclasses
import warnings
from pathlib import Path

import numpy as np
import pytest

import shiftbench
from shiftbench import api
from shiftbench.registry import load
from shiftbench.sph.surface import detect_surface
from shiftbench.testing import _lattice, _shift, _walled, run_case_checks, run_checks

import command

OLD_PLUGINS = Path(__file__).parent / "api_0_1"

#: what API 0.2 documents (docs/shifter-contract.md, docs/case-contract.md): a name leaves this
#: list only with a deprecation (DEPRECATED below) and a CHANGELOG.md line
DOCUMENTED = {
    "Shifter": ["name", "description", "parameters", "supports", "free_surface_treatment",
                "frame_invariant", "setup", "shift", "shift_cap", "surface_treatment",
                "declaration_error", "enters"],
    "Case": ["name", "description", "parameters", "build", "measure", "check", "add_body_force",
             "warmup_copy", "estimated_particles", "speed_bound", "wall_motion", "periodic_box",
             "exact_outline", "snapshot_window", "snapshot_fields", "report_figures", "report_tables",
             "suites_dir", "metric", "require_spacings", "h", "metrics", "readings", "headlines",
             "summary", "comparisons", "references", "sample_instants", "sample_dt",
             "default_suite", "nu", "alpha", "viscous_term", "pressure_force", "wall_slip",
             "has_walls", "negative_pressure", "resolution"],
    "Solver": ["check", "describe", "equation_of_state", "setup", "time_step",
               "planned_time_step", "step", "neighbors", "body_forces", "limit_shift",
               "diagnostics", "phase_timings", "neighbor_stats", "rhs_evaluations",
               "takes_shifting_velocity", "set_shifting_velocity", "shift_interval"],
    "ShiftContext": ["state", "neighbors", "h", "dx", "dt", "t", "step", "c0", "rho0", "u_ref",
                     "timings", "timer", "pairs", "surface", "stage"],
    "ParticleState": ["data", "mass", "walls", "n", "pos", "vel", "rho", "volume", "copy"],
    "WallParticles": ["pos0", "body", "bodies", "mass", "rho0", "pos", "vel", "p", "rho", "vol",
                      "vvisc", "n", "copy"],
    "ShiftResult": ["displacement", "flagged", "iterations", "system_size", "residual", "extra",
                    "correct_fields", "velocity"],
    "Parameter": ["default", "unit", "doc", "choices", "low", "high", "low_open", "type",
                  "convert", "describe"],
    "MeasureContext": ["eos", "forces", "force"],
    "Pairs": ["i", "j", "rx", "ry", "r", "vol", "wall", "sum"],
    "Reading": ["metric", "t", "over", "key", "label"],
}
#: names of API 0.1 that were removed or renamed: (class, name, the replacement the warning names)
DEPRECATED = [("ShiftContext", "wall", "state.walls"),
              ("WallParticles", "force", "ctx.force"),
              ("Case", "measure(state, t)", "measure(self, state, t, ctx)")]


def instances():
    """One object of each class, so that instance attributes count too."""
    state = _walled(_lattice(jitter=0.1))
    from shiftbench.neighbors import NeighborList
    nl = NeighborList(0.03, 0.005).rebuild(state.pos, state.walls)
    ctx = api.ShiftContext(state, nl, h=0.015, dx=0.01, dt=1e-3, t=0.0, step=1, c0=15.0,
                           rho0=1000.0, u_ref=1.0, surface_detector=detect_surface)
    return {"ShiftContext": ctx, "ParticleState": state, "WallParticles": state.walls,
            "ShiftResult": api.ShiftResult(), "Parameter": api.Parameter(1.0),
            "MeasureContext": api.MeasureContext(None), "Pairs": ctx.pairs()}


def has(cls, obj, name) -> bool:
    fields = {f.name for f in dataclasses.fields(cls)} if dataclasses.is_dataclass(cls) else set()
    return hasattr(cls, name) or name in fields or (obj is not None and hasattr(obj, name))


def test_every_documented_name_is_there():
    objs = instances()
    missing = [f"{c}.{n}" for c, names in DOCUMENTED.items() for n in names
               if not has(getattr(api, c), objs.get(c), n)]
    assert not missing, f"documented names gone without a deprecation: {missing}"


def test_the_version_is_public_and_recorded():
    assert api.API_VERSION == shiftbench.API_VERSION == "0.2"
    from shiftbench.provenance import versions
    assert versions()["api"] == api.API_VERSION
    out = command.shiftbench("list", "-v", "shifters")
    assert f"plugin API {api.API_VERSION}" in out.stdout
    changelog = (Path(__file__).parents[1] / "CHANGELOG.md").read_text()
    assert f"API {api.API_VERSION}" in changelog
    for _, name, _ in DEPRECATED:
        assert name.split("(")[0] in changelog, name


def test_removed_names_warn_and_still_work():
    state = _walled(_lattice(jitter=0.1))
    from shiftbench.neighbors import NeighborList
    nl = NeighborList(0.03, 0.005).rebuild(state.pos, state.walls)
    ctx = api.ShiftContext(state, nl, h=0.015, dx=0.01, dt=1e-3, t=0.0, step=1, c0=15.0,
                           rho0=1000.0, u_ref=1.0, surface_detector=detect_surface)
    with pytest.warns(DeprecationWarning, match="state.walls"):
        wall = ctx.wall
    assert wall.dtype == np.bool_ and wall.shape == (state.n,) and not wall.any()
    with pytest.warns(DeprecationWarning, match="ctx.force"):
        assert state.walls.force == {}

    class Old(api.Case):
        name = "old"

        def measure(self, state, t):
            return {"n": float(state.n), "force": state.walls.force["tank"][1]}

    forces = {"tank": (1.0, 2.0, 3.0, 4.0)}
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        row = Old().measure(state, 0.5, api.MeasureContext(None, forces))
    assert row == {"n": float(state.n), "force": 2.0}
    assert any("measure(self, state, t, ctx)" in str(w.message) for w in seen)


def test_plugins_written_for_0_1_pass_check_plugin():
    registry = load(plugins_dirs=[OLD_PLUGINS], autoload=False)
    notes: list[str] = []
    verdicts = run_checks(registry.get("shifters", "old_lind"), notes)
    verdicts += run_case_checks(registry.get("cases", "old_pool"), notes)
    assert not [v for v in verdicts if v[1] in ("FAIL", "ERROR")], verdicts
    assert any("ShiftContext.wall" in n for n in notes)
    assert any("WallParticles.force" in n for n in notes)
    assert any("measure(state, t)" in n for n in notes)


def test_check_plugin_lists_the_deprecations():
    out = command.shiftbench("check-plugin", "old_lind", "--plugins-dir", OLD_PLUGINS)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "deprecated: ShiftContext.wall" in out.stdout


@pytest.mark.parametrize("declaration, message", [
    ('supports = ("wall",)', "Shifter.supports has unknown word 'wall' (known: periodic, walls)"),
    ('supports = "walls"', "Shifter.supports must be a tuple of words"),
    ('free_surface_treatment = "projected"', "is not a known treatment (known: none, "
                                             "tangential, taper, excluded)"),
])
def test_declarations_are_checked_at_registration(tmp_path, declaration, message):
    (tmp_path / "typo.py").write_text(f'''
from shiftbench import Shifter, hookimpl
class Typo(Shifter):
    name = "typo"
    description = "a declaration with a typo"
    {declaration}
@hookimpl
def shiftbench_register_shifters():
    return [Typo]
''')
    registry = load(plugins_dirs=[tmp_path], autoload=False)
    assert "typo" not in registry.names("shifters")
    reason = next(u.reason for u in registry.unavailable if u.name == "typo")
    assert message in reason
    with pytest.raises(api.ParameterError, match="unavailable"):
        registry.get("shifters", "typo")


def test_unknown_shifter_names_the_file_that_defines_it(tmp_path):
    (tmp_path / "my_plugins").mkdir()
    (tmp_path / "my_plugins" / "shiftbench_lind.py").write_text(
        (OLD_PLUGINS / "old_lind.py").read_text().replace('"old_lind"', '"lind"'))
    out = command.shiftbench("run", "oscillating_droplet", "--shifter", "lind", cwd=tmp_path)
    assert out.returncode == 2
    assert ("unknown shifter 'lind'" in out.stderr and "my_plugins/shiftbench_lind.py defines it: "
            "add --plugins-dir my_plugins" in out.stderr), out.stderr
    assert len(out.stderr.strip().splitlines()) == 1
