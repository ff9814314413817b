"""Suites: run files (TOML) that define a set of runs, run them resumably, then report.

A suite's runs are interleaved (every method once per repetition) and run serially
with a fixed thread count, so machine drift hits all methods alike. Completed runs
already in the output tables are skipped unless ``force``; a suite extended with a new
shifter runs only that shifter.
"""
from __future__ import annotations

import sys
from importlib import resources
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from shiftbench.api import ParameterError
from shiftbench.runner import RunSpec, build_components

KEYS = {"name", "description", "case", "solver", "shifters", "repeat", "threads", "sample_dt",
        "default_profile", "profiles", "params"}


def builtin_names() -> list[str]:
    return sorted(p.name[:-5] for p in resources.files("shiftbench.suites").iterdir()
                  if p.name.endswith(".toml"))


def load(name_or_path: str) -> dict:
    """A suite definition from a built-in name or a TOML file path."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        if not path.is_file():
            raise ParameterError(f"suite file '{path}' does not exist")
        text = path.read_text()
    else:
        if name_or_path not in builtin_names():
            raise ParameterError(f"unknown suite '{name_or_path}' (known: "
                                 f"{', '.join(builtin_names())}, or a .toml run file)")
        text = resources.files("shiftbench.suites").joinpath(f"{name_or_path}.toml").read_text()
    try:
        spec = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"suite '{name_or_path}' is not valid TOML: {exc}") from None
    unknown = sorted(set(spec) - KEYS)
    if unknown:
        raise ParameterError(f"suite '{name_or_path}': unknown key '{unknown[0]}' "
                             f"(known: {', '.join(sorted(KEYS))})")
    for key in ("case", "shifters"):
        if key not in spec:
            raise ParameterError(f"suite '{name_or_path}' needs '{key}'")
    return spec


def sweep(case_params: dict) -> list[dict]:
    """Case parameters with list values expanded into their product, in the listed order:
    ``{dx = [0.04, 0.02], t_end = 1}`` gives two points."""
    points = [{}]
    for key, value in case_params.items():
        values = value if isinstance(value, list) else [value]
        if not values:
            raise ParameterError(f"suite: case parameter '{key}' has an empty list")
        points = [{**p, key: v} for p in points for v in values]
    return points


def plan(suite: dict, registry, profile: str | None = None, shifters: list[str] | None = None,
         repeat: int | None = None) -> tuple[list[RunSpec], dict]:
    """The run specs of a suite (interleaved by repetition) and the resolved settings."""
    profiles = suite.get("profiles", {})
    profile = profile or suite.get("default_profile")
    settings = {k: suite[k] for k in ("solver", "repeat", "threads", "sample_dt") if k in suite}
    case_params: dict = {}
    if profile is not None:
        if profile not in profiles:
            raise ParameterError(f"suite has no profile '{profile}' "
                                 f"(known: {', '.join(profiles) or 'none'})")
        prof = dict(profiles[profile])
        case_params.update(prof.pop("case", {}))
        settings.update(prof)
    if repeat is not None:
        settings["repeat"] = repeat
    params = {k: dict(v) for k, v in suite.get("params", {}).items()}
    case_params = {**params.pop("case", {}), **case_params}
    solver_params = params.pop("solver", {})
    names = shifters or list(suite["shifters"])
    specs = []
    for rep in range(int(settings.get("repeat", 1))):
        for point in sweep(case_params):
            for name in dict.fromkeys(names):
                spec = RunSpec(suite["case"], name, settings.get("solver", "wcsph"), point,
                               solver_params, params.get(name, {}), rep,
                               float(settings.get("sample_dt", 0.05)))
                build_components(registry, spec)  # checks names and parameters before any run
                specs.append(spec)
    settings["profile"] = profile
    return specs, settings
