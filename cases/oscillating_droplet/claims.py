"""The NIIPS paper's claims on the droplet against what the report measured: one row per claim,
generated from the report's tables (never typed in), with a verdict word.

The claims are the fragment's (Table II and its text): the axis errors at tU/R = 15.687, the
dissipation against the explicit method at tU/R = 20 ("enhances the dissipation by 43 %", read
both ways), the share of particles in the linear system in every step (Fig. 6), "only 26 % more
expensive than the Explicit shifting" and the relative CPU times of Table II. They are measured
at the paper's setup (dx = 0.01 m, methods with their defaults) when the report holds it, else at
its finest dx, which the table then names.
"""
from __future__ import annotations

import math

import pandas as pd

#: a claim counts as reproduced when the measured value is within these of the paper's
#: (relative to the paper's value; a CPU time is steadier than an error, so its band is narrower)
TOLERANCE = {"axis": 0.25, "dissipation": 0.25, "cost": 0.10}
#: the paper's resolution [m] (Table I)
PAPER_DX = 0.01
#: the methods as the claims name them: our label of each
IMPLICIT, EXPLICIT, NONE = "lniips", "delta_plus", "no_shifting"


def _label(acc: pd.DataFrame, shifter: str) -> str:
    """The label a claim reads for a method: the method at its defaults, else its only variant
    in the table (a sensitivity profile sets a parameter of it), else the name (no rows)."""
    labels = list(dict.fromkeys(acc.loc[acc["shifter"] == shifter, "label"])) \
        if "shifter" in acc else []
    return shifter if shifter in labels or len(labels) != 1 else labels[0]


def _value(acc: pd.DataFrame, label: str, key: str) -> float:
    rows = acc[(acc["label"] == label) & (acc["status"] == "completed")]
    if rows.empty or key not in rows:
        return math.nan
    return float(pd.to_numeric(rows[key], errors="coerce").median())


#: the start-up the droplet needs to leave its lattice [s]: the system share is also given
#: after it, so that a reader sees whether the claim fails at the start only
STARTUP = 1.0


def _system_share(ts: pd.DataFrame, dx: float, label: str) -> tuple[float, float, float]:
    """(mean, largest, largest after STARTUP) share of the particles in the linear system over
    the steps of the implicit method's first repetition at dx (NaN without the columns)."""
    cols = ("shift_system_fraction_mean", "shift_system_fraction_max")
    run = ts[(ts["label"] == label) & (ts["dx"] == dx)]
    if run.empty or not all(c in run for c in cols):
        return math.nan, math.nan, math.nan
    run = run[run["repeat"] == run["repeat"].min()].sort_values("t").iloc[1:]
    later = run.loc[run["t"] > STARTUP, cols[1]]
    return (float(run[cols[0]].mean()), float(run[cols[1]].max()),
            float(later.max()) if len(later) else math.nan)


#: the verdict of a cost claim whose CPU times were measured on a busy machine
BUSY = "indicative only (busy machine)"


def _busy(acc: pd.DataFrame) -> bool:
    """Whether any completed run the CPU ratios come from ran on a busy machine."""
    if "machine_busy" not in acc:
        return False
    done = acc[acc["status"] == "completed"]
    return bool(done["machine_busy"].fillna(False).astype(bool).any())


def _verdict(ours: float, paper: float, tolerance: float | None, *, below: bool = False,
             busy: bool = False) -> str:
    if not math.isfinite(ours):
        return "not measured"
    if busy:
        return BUSY
    if below:
        return "reproduced" if ours < paper else "not reproduced"
    return "reproduced" if abs(ours - paper) <= tolerance * abs(paper) else "not reproduced"


def ledger(acc: pd.DataFrame, ts: pd.DataFrame) -> tuple[pd.DataFrame, float | None]:
    """The claims table from the accuracy table ``acc`` and the time series ``ts`` of one
    report part, and the dx it was measured at (None: no run of the implicit method)."""
    implicit = _label(acc, IMPLICIT)
    done = acc[(acc["label"] == implicit) & (acc["status"] == "completed")]
    if done.empty:
        return pd.DataFrame(), None
    dx = PAPER_DX if (done["dx"] == PAPER_DX).any() else float(done["dx"].min())
    acc = acc[acc["dx"] == dx]
    explicit = _label(acc, EXPLICIT)
    axis, cost, diss = TOLERANCE["axis"], TOLERANCE["cost"], TOLERANCE["dissipation"]
    e_implicit = _value(acc, implicit, "mechanical_energy_error@20")
    e_explicit = _value(acc, explicit, "mechanical_energy_error@20")
    r_implicit = _value(acc, implicit, "relative_cpu")
    r_explicit = _value(acc, explicit, "relative_cpu")
    mean_share, max_share, later_share = _system_share(ts, dx, implicit)
    busy = _busy(acc)
    rows = [  # (claim, the paper's value, ours, relative tolerance; None: "below it")
        ("semi-major axis error at tU/R = 15.687 (L-NIIPS)", 0.022,
         _value(acc, implicit, "axis_error_a@15.687"), axis),
        ("semi-minor axis error at tU/R = 15.687 (L-NIIPS)", 0.024,
         _value(acc, implicit, "axis_error_b@15.687"), axis),
        ("43 % less dissipation than Explicit at tU/R = 20: 1 - |E_L| / |E_X|", 0.43,
         1.0 - abs(e_implicit) / abs(e_explicit), diss),
        ("43 % more dissipation than Explicit at tU/R = 20: |E_L| / |E_X| - 1", 0.43,
         abs(e_implicit) / abs(e_explicit) - 1.0, diss),
        ("under 7 % of the particles in the linear system in every step (Fig. 6)", 0.07,
         max_share, None),
        ("L-NIIPS 26 % more expensive than Explicit (Table II: 1.36 - 1.10)", 0.26,
         r_implicit - r_explicit, cost),
        ("relative CPU of Explicit (Table II)", 1.10, r_explicit, cost),
        ("relative CPU of L-NIIPS (Table II)", 1.36, r_implicit, cost),
    ]
    table = pd.DataFrame([{
        "claim": claim, "paper": paper, "measured": ours,
        "ratio": ours / paper if math.isfinite(ours) else math.nan,
        "reproduced when": "below it" if tol is None else f"within {tol:.0%} of it",
        "verdict": _verdict(ours, paper, tol, below=tol is None,
                            busy=busy and tol == cost)}
        for claim, paper, ours, tol in rows])
    table.attrs.update(mean_share=mean_share, later_share=later_share, implicit=implicit,
                       explicit=explicit, busy=busy)
    return table, dx


def _implicit_choices(sm: pd.DataFrame, dx: float, label: str) -> str:
    """The loop and surface choices the implicit method's run recorded (its ``params``)."""
    import json
    rows = sm[(sm["label"] == label) & (sm["dx"] == dx)]
    try:
        params = json.loads(rows["params"].iloc[0])["shifter"]
    except (IndexError, KeyError, TypeError, ValueError):
        return "parameters not recorded"
    return ", ".join(f"{k}={params[k]}" for k in ("on_rise", "free_surface", "cap_mode")
                     if k in params)


def _fraction(value: float) -> str:
    return f"{value:.4f}" if math.isfinite(value) else "not measured"


def write(report) -> list[str]:
    """The claims table of one report part (claims.md / .csv); nothing without L-NIIPS runs."""
    table, dx = ledger(report.accuracy, report.ts)
    if dx is None:
        return []
    implicit = table.attrs["implicit"]
    rms = {m: _value(report.accuracy[report.accuracy["dx"] == dx], implicit, f"{m}_rms@20")
           for m in ("axis_error_a", "axis_error_b")}
    setup = ("the paper's resolution" if dx == PAPER_DX else
             f"dx = {dx:g} m, not the paper's {PAPER_DX:g} m: read the verdicts with that in mind")
    reproduced = int((table["verdict"] == "reproduced").sum())
    ran = _implicit_choices(report.sm, dx, implicit)
    text = (f"Measured at dx = {dx:g} m ({setup}) with every method at the defaults of its "
            f"run (L-NIIPS as {implicit}: {ran}; Explicit as {table.attrs['explicit']}): "
            f"{reproduced} of {len(table)} claims reproduced. Values are fractions (0.022 = "
            "2.2 %), relative CPU times ratios; a tolerance is relative to the paper's value. "
            "The two dissipation rows are the two readings of \"enhances the dissipation by "
            "43 %\"; E is the mechanical-energy error at tU/R = 20. The system share is the "
            f"largest over the steps (its mean: {_fraction(table.attrs['mean_share'])}; the "
            f"largest after t = {STARTUP:g} s: {_fraction(table.attrs['later_share'])}). One instant can mislead: 15.687 s lies near a trough of the axis errors; "
            "over the whole run L-NIIPS's RMS axis errors are "
            + " and ".join(_fraction(v) for v in rms.values())
            + " (semi-major, semi-minor; accuracy.md has every method's)."
            + (" The CPU times were measured on a busy machine (`machine_busy`): the cost "
               "claims' ratios are shown, but judged only on an idle one (instruction counts, "
               "`--count-instructions`, do not depend on it)." if table.attrs["busy"] else "")
            + " Generated from the "
            "report's tables by cases/oscillating_droplet/claims.py.")
    return [report.save_table(table, "claims", "The NIIPS paper's claims, measured", text)]
