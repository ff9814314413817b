"""Reports from the result tables alone: accuracy, relative CPU time, phases, figures.

Everything here reads ``timeseries.parquet`` / ``summary.parquet`` (and the optional
``snapshots`` files); nothing reruns a simulation. What a case measures and how its table
reads it comes from the case's declarations (:class:`shiftbench.api.Case`: metrics,
readings, comparisons, references); a case that is not registered where the report is made,
or that declares nothing, is reported plainly (every numeric metric against t). Figures are
written headless (matplotlib Agg) as PNG and PDF, one subject per file.
"""
from __future__ import annotations

import json
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from shiftbench import markup as md
from shiftbench import results
from shiftbench.api import Case, Metric, Reading, Shifter
from shiftbench.schema import DIAGNOSTICS, IDENT, RELATIVE_CPU

LINESTYLES = ("-", "--", ":", "-.")


# -- labels, baseline, readings -------------------------------------------------------------------

def run_labels(summary: pd.DataFrame, registry=None) -> pd.Series:
    """The label of each run (``shifter[param=value,...]``): the summary's ``label`` column, or
    for tables written before it existed, the shifter and its non-default parameters."""
    if "label" in summary.columns:
        return summary["label"].astype(str)
    labels = []
    for _, row in summary.iterrows():
        params = json.loads(row["params"])["shifter"]
        defaults = {}
        if registry is not None:
            try:
                cls = registry.get("shifters", row["shifter"])
                defaults = {k: p.default for k, p in cls.parameters.items()}
            except Exception:  # plugin no longer installed: show every parameter
                defaults = {}
        extra = [f"{k}={v}" for k, v in params.items() if defaults.get(k, object()) != v]
        labels.append(row["shifter"] + (f"[{','.join(extra)}]" if extra else ""))
    return pd.Series(labels, index=summary.index)


def case_variants(summary: pd.DataFrame) -> pd.Series:
    """The section each run is reported in: its case, and when runs of one case at one dx
    differ in a case or solver parameter (a sweep over ``A0``, two ``t_end``), the case with
    those values, e.g. ``elliptical_drop[A0=100]``: runs of different physics never share a
    table, a cell or a scorecard rank. A parameter that only follows dx (``H_over_dx``) is
    the resolution, not a variant."""
    if "params" not in summary.columns or summary.empty:
        return summary["case"].astype(str)
    flat = {}  # row index -> {"case.A0": 100.0, "solver.alpha": ..., ...} (dx left out)
    for i, text in summary["params"].items():
        try:
            params = json.loads(text)
            flat[i] = {f"{part}.{k}": v for part in ("case", "solver")
                       for k, v in (params.get(part) or {}).items() if k != "dx"}
        except (TypeError, ValueError, AttributeError):
            flat[i] = {}
    table = pd.DataFrame.from_dict(flat, orient="index").reindex(summary.index).astype(str)
    names = summary["case"].astype(str).copy()
    for case, rows in summary.groupby("case", sort=False):
        values = table.loc[rows.index]
        varying = [c for c in values.columns
                   if values[c].groupby(rows["dx"]).nunique(dropna=False).max() > 1]
        if varying:
            for i in rows.index:
                tags = [f"{c.split('.', 1)[1]}={_short_value(flat[i].get(c))}" for c in varying]
                names[i] = f"{case}[{','.join(tags)}]"
    return names


def _short_value(v) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def default_baseline(sm: pd.DataFrame, registry=None) -> str | None:
    """The label of the runs whose shifter is the base class's no-op, if exactly one label."""
    if "shifts_nothing" in sm.columns:
        noop = sm[sm["shifts_nothing"].astype(bool)]
    elif registry is not None:
        def is_noop(name):
            try:
                return registry.get("shifters", name).shift is Shifter.shift
            except Exception:
                return False
        noop = sm[[is_noop(n) for n in sm["shifter"]]]
    else:
        return None
    labels = set(noop["label"])
    return labels.pop() if len(labels) == 1 else None


def _at(ts: pd.DataFrame, t: float) -> pd.DataFrame:
    sel = ts[np.isclose(ts["t"], t, rtol=0, atol=1e-9)]
    return sel.drop_duplicates("run_id", keep="last").set_index("run_id")


def reading_value(run: pd.DataFrame, reading: Reading, completed: bool) -> float:
    """The value of a reading in one run's rows (NaN when the run did not reach the instant)."""
    if reading.metric not in run.columns or run.empty:
        return math.nan
    if reading.over != "instant":
        return _statistic(run, reading, completed)
    if reading.t is None:
        return float(run[reading.metric].iloc[-1]) if completed else math.nan
    sel = run[np.isclose(run["t"], reading.t, rtol=0, atol=1e-9)]
    return float(sel[reading.metric].iloc[-1]) if len(sel) else math.nan


def _statistic(run: pd.DataFrame, reading: Reading, completed: bool) -> float:
    """RMS (trapezoidal in time) or largest magnitude of a metric from the run's start to the
    reading's instant (its end for None); NaN when the run did not get there."""
    t = run["t"].to_numpy(float)
    end = t[-1] if reading.t is None else reading.t
    if not (completed if reading.t is None else t[-1] >= end - 1e-9):
        return math.nan
    keep = t <= end + 1e-9
    v = run[reading.metric].to_numpy(float)[keep]
    t, v = t[keep][np.isfinite(v)], v[np.isfinite(v)]
    if v.size == 0:
        return math.nan
    if reading.over == "max":
        return float(np.abs(v).max())
    span = t[-1] - t[0]
    return float(np.sqrt(np.trapezoid(v * v, t) / span)) if span > 0 else float(abs(v[-1]))


def numeric_metrics(ts: pd.DataFrame) -> list[str]:
    """The case's own numeric columns: everything but identification and runner diagnostics."""
    skip = set(IDENT) | {m.name for m in DIAGNOSTICS} | {
        "flagged_fraction", "shift_iterations", "system_size", "residual"}
    return [c for c in ts.columns if c not in skip and not c.startswith("shift_")
            and pd.api.types.is_numeric_dtype(ts[c]) and not pd.api.types.is_bool_dtype(ts[c])
            and ts[c].notna().any()]  # a column of another case's runs: nothing to draw


# -- one case's part of a report -----------------------------------------------------------------

#: the tables the report writes itself, which a case's own may not replace
_OWN_TABLES = frozenset({"accuracy", "relative_cpu", "scaling", "phases", "scorecard", "index"})


@dataclass
class CaseReport:
    """One case's tables and where its figures go; what a case's ``report_figures`` receives.

    ``ts`` and ``sm`` hold this case's rows only, with a ``label`` column (method variant)
    and ``curve`` (the label, plus the dx when several resolutions are present). ``case`` is
    the case's name, with the swept values when runs of the case differ in another parameter
    than dx (``elliptical_drop[A0=100]``, see ``case_variants``): one physics per report part.
    """

    case: str
    cls: type[Case] | None
    ts: pd.DataFrame
    sm: pd.DataFrame
    results_dir: Path
    out: Path
    baseline: str | None = None
    figures: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    #: the accuracy table, once the case's part of the report is written
    accuracy: pd.DataFrame | None = None
    #: particle figures coloured by these fields besides the surface class (PARTICLE_FIELDS)
    particle_fields: tuple[str, ...] = ()
    #: the files each figure is written as (PNG always; PDF when the report is asked for it)
    formats: tuple[str, ...] = ("png",)
    #: the case's own tables written with save_table: (file stem, title)
    tables: list[tuple[str, str]] = field(default_factory=list)

    @property
    def declared(self) -> type[Case]:
        """The case class, or the bare base class when the case is not registered here."""
        return self.cls if self.cls is not None else Case

    def readings(self) -> list[Reading]:
        if self.cls is not None and self.cls.readings:
            return list(self.cls.readings)
        return [Reading(m) for m in numeric_metrics(self.ts)]

    def metric(self, name: str) -> Metric:
        for m in DIAGNOSTICS:
            if m.name == name:
                return m
        return self.declared.metric(name)

    def instance(self, run_id: str) -> Case | None:
        """The case with a run's parameters (for its exact outline), None if unavailable."""
        if self.cls is None:
            return None
        row = self.sm[self.sm["run_id"] == run_id].iloc[0]
        try:
            return self.cls(**json.loads(row["params"])["case"])
        except Exception:  # parameters renamed since the run: no overlay rather than no report
            return None

    def source(self, run_id: str) -> Path:
        """The results folder a run's tables and snapshots come from."""
        if SOURCE in self.sm.columns:
            return Path(self.sm.loc[self.sm["run_id"] == run_id, SOURCE].iloc[0])
        return self.results_dir

    def snapshot(self, run_id: str, t: float) -> dict | None:
        attempt = None
        if "attempt" in self.sm.columns:
            attempt = self.sm.loc[self.sm["run_id"] == run_id, "attempt"].iloc[0]
        try:
            return results.load_snapshot(self.source(run_id), run_id, t,
                                         attempt if isinstance(attempt, str) else None)
        except results.DamagedTable as exc:  # drawn without it, said once
            if str(exc) not in self.notes:
                self.notes.append(str(exc))
            return None

    def colors(self) -> dict[str, tuple]:
        """One colour per method label, the same in every figure of the report."""
        return method_colors(self.sm["label"])

    def save(self, fig, name: str) -> str:
        """Write fig as name.png (and name.pdf with ``formats``) into the report folder and
        close it. The PNG is for a screen (SCREEN_DPI, 256 colours: a third of the bytes of
        a 150 dpi full-colour file, lines and markers alike to the eye); the PDF is the
        full-resolution figure."""
        import matplotlib.pyplot as plt
        for ext in self.formats:
            if ext == "png":
                _save_screen_png(fig, self.out / f"{name}.png")
            else:
                fig.savefig(self.out / f"{name}.{ext}")
        plt.close(fig)
        self.figures.append(name)
        return name

    def save_table(self, frame: pd.DataFrame, name: str, title: str, text: str = "") -> str:
        """Write a table of the case's own as name.csv and name.md (the title, ``text`` as
        Markdown and the table), shown in the case's part of index.md and index.html; returns
        the name. ``text`` is the case's own prose: escape values it did not write (md.text)."""
        if not re.fullmatch(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}", name) or name in _OWN_TABLES:
            raise ValueError(f"report table name {name!r}: a plain file name (letters, digits, "
                             f"_ . -) other than {', '.join(sorted(_OWN_TABLES))}")
        frame.to_csv(self.out / f"{name}.csv", index=False)
        head = f"# {md.text(title)}\n\n" + (f"{text}\n\n" if text else "")
        (self.out / f"{name}.md").write_text(head + _markdown(frame, "nothing to show"))
        self.tables.append((name, title))
        return name


#: the resolution of a report's PNG figures [dots per inch]
SCREEN_DPI = 100


def _save_screen_png(fig, path: Path) -> None:
    """fig as a palette PNG at SCREEN_DPI (Pillow, which matplotlib installs)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from PIL import Image
    # One draw into Agg's buffer: savefig draws a laid-out figure twice (once to lay it out);
    # Figure.draw lays it out itself. Measured (pixel-identical files): a one-run report in 4.7 s
    # of CPU instead of 5.7 s.
    fig.set_dpi(SCREEN_DPI)
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    image = Image.frombuffer("RGBA", canvas.get_width_height(), canvas.buffer_rgba(), "raw",
                             "RGBA", 0, 1)
    # the fast octree: 30 ms a figure, less than writing the full-colour file
    image.convert("RGB").quantize(256, method=Image.Quantize.FASTOCTREE).save(path)




def accuracy_table(cr: CaseReport) -> pd.DataFrame:
    """One row per run: the case's readings and comparisons, flagged share, relative CPU."""
    rows = []
    readings = cr.readings()
    for _, s in cr.sm.iterrows():
        run = cr.ts[cr.ts["run_id"] == s["run_id"]].sort_values("t")
        completed = s["status"] == "completed"
        row = {"run_id": s["run_id"], "label": s["label"], "shifter": s["shifter"], "dx": s["dx"],
               "n_particles": s["n_particles"], "status": s["status"],
               "t_reached": s.get("t_reached", math.nan),
               # older tables have no such column: the law's treatment is then unknown
               "free_surface_treatment": str(s.get("free_surface_treatment", "") or "")}
        row.update({r.key: reading_value(run, r, completed) for r in readings})
        moved = run["flagged_fraction_mean"].iloc[1:] if "flagged_fraction_mean" in run else []
        row["flagged_mean"] = float(np.mean(moved)) if len(moved) else math.nan
        # the largest share of one step (older tables: of a sample interval's mean)
        most = run["flagged_fraction_max"].iloc[1:] if "flagged_fraction_max" in run else moved
        row["flagged_max"] = float(np.max(most)) if len(most) else math.nan
        # what the run cost in conservation (every case: the runner's columns; docs/usage.md)
        for column, key in (("volume_change", "volume_drift"), ("mass_change", "mass_drift")):
            values = pd.to_numeric(run[column], errors="coerce") if column in run else []
            row[key] = float(values.iloc[-1]) if completed and len(values) else math.nan
        row["cpu_s"], row["wall_s"] = s["cpu_s"], s["wall_s"]
        busy = s.get("machine_busy", False)  # older tables: no column, or NaN
        row["machine_busy"] = isinstance(busy, (bool, np.bool_)) and bool(busy)
        rows.append(row)
    acc = pd.DataFrame(rows)
    if acc.empty:
        return acc
    acc = acc.sort_values("dx", kind="stable", ascending=False).reset_index(drop=True)
    for comp in (cr.cls.comparisons if cr.cls is not None else ()):
        key = comp.reading.key
        ref = acc[acc["label"] == comp.reference].groupby("dx")[key].median() if key in acc else {}
        acc[comp.name] = [1.0 - abs(r[key]) / abs(ref[r["dx"]])
                          if key in acc and r["dx"] in ref and ref[r["dx"]] != 0 else math.nan
                          for _, r in acc.iterrows()]
    # each run over the baseline of its own cell and invocation (relative_cpu_table)
    cells = _cells(cr.sm)
    is_base = (cr.sm["label"] == cr.baseline) & (cr.sm["status"] == "completed")
    base = pd.Series(cr.sm.loc[is_base, "cpu_s"].to_numpy(), index=cells[is_base].to_numpy())
    base = base[~base.index.duplicated()]
    cell_of = dict(zip(cr.sm["run_id"], cells))
    acc[RELATIVE_CPU] = [r["cpu_s"] / base[cell_of[r["run_id"]]]
                         if r["status"] == "completed" and cell_of[r["run_id"]] in base.index
                         else math.nan for _, r in acc.iterrows()]
    return acc


#: repetitions of one ratio that spread by more than this are marked in the report
SPREAD_WARN = 0.10


def _cells(done: pd.DataFrame) -> pd.Series:
    """Each run's cell and invocation: a ratio pairs a run with the baseline run of the same
    cell made by the same command, never with one from another invocation (tables written
    before cells or invocations existed: dx and repetition, or the cell alone)."""
    fallback = done["dx"].astype(str) + ".r" + done["repeat"].astype(str)
    cell = done["cell"].fillna(fallback) if "cell" in done.columns else fallback
    if "invocation" in done.columns:
        cell = cell + "@" + done["invocation"].fillna("").astype(str)
    return cell


def relative_cpu_table(cr: CaseReport) -> pd.DataFrame:
    """CPU time relative to the baseline method per dx. Each ratio is taken inside one cell
    (the methods of one parameter set and repetition, run on one machine in one job) and
    only when the run and the baseline ran on the same host; the table gives the median over
    cells (repetitions) and their min-max, ``spread_warning`` when that range exceeds
    SPREAD_WARN of the median, and ``busy_runs`` where the machine was busy."""
    rows = []
    refs = {r.shifter: r.values[RELATIVE_CPU] for r in
            (cr.cls.references if cr.cls is not None else ()) if RELATIVE_CPU in r.values}
    done = cr.sm[cr.sm["status"] == "completed"].copy()
    done["_cell"] = _cells(done)
    host = done["host"].fillna("") if "host" in done.columns else pd.Series("", index=done.index)
    done["_host"] = host
    base = done[done["label"] == cr.baseline].drop_duplicates("_cell").set_index("_cell")
    if base.empty:
        return pd.DataFrame(rows)
    same_host = done["_host"].to_numpy() == base["_host"].reindex(done["_cell"]).to_numpy()
    done["_rel_cpu"] = (done["cpu_s"].to_numpy() / base["cpu_s"].reindex(done["_cell"]).to_numpy())
    done["_rel_wall"] = (done["wall_s"].to_numpy() / base["wall_s"].reindex(done["_cell"]).to_numpy())
    done.loc[~same_host, ["_rel_cpu", "_rel_wall"]] = np.nan
    counted = "instructions_per_step" in done.columns
    if counted:  # a count is the same on any host: no host condition
        instr = done["instructions_per_step"].astype(float)
        done["_rel_instr"] = (instr.to_numpy() / instr[done["label"] == cr.baseline]
                              .groupby(done["_cell"]).first().reindex(done["_cell"]).to_numpy())
    busy = (done["machine_busy"].fillna(False).astype(bool) if "machine_busy" in done.columns
            else pd.Series(False, index=done.index))
    base_busy = busy[done["label"] == cr.baseline].groupby(done["_cell"]).any()
    done["_busy"] = busy.to_numpy() | base_busy.reindex(done["_cell"]).fillna(False).to_numpy()
    for dx, group in done.groupby("dx"):
        for label, g in group.groupby("label", sort=False):
            rel = g["_rel_cpu"].dropna()
            if rel.empty:
                continue
            med = rel.median()
            rows.append({
                "dx": dx, "label": label, "repeats": len(rel), RELATIVE_CPU: med,
                "relative_cpu_min": rel.min(), "relative_cpu_max": rel.max(),
                "spread_warning": bool(len(rel) > 1 and (rel.max() - rel.min()) > SPREAD_WARN * med),
                "busy_runs": int(g.loc[g["_rel_cpu"].notna(), "_busy"].sum()),
                "relative_wall": g["_rel_wall"].median(),
                "reference": refs.get(label, math.nan),
                "cpu_s": g["cpu_s"].median(), "wall_s": g["wall_s"].median(),
                "shift_wall_s": g["shift_wall_s"].median(), "compile_s": g["compile_s"].median(),
                "n_particles": int(g["n_particles"].iloc[0]), "n_steps": int(g["n_steps"].iloc[0]),
                "threads": int(g["threads"].iloc[0]),
                **({"instructions_per_step": g["instructions_per_step"].astype(float).median(),
                    "instructions_steps": g["instructions_steps"].max(),
                    "relative_instructions": g["_rel_instr"].median()} if counted else {}),
            })
    return pd.DataFrame(rows)


def missing_ratios(cr: CaseReport, rel: pd.DataFrame) -> list[str]:
    """Why a completed method has no relative CPU time at a dx: each ratio needs a completed
    baseline run in the same cell, made by the same command on the same host."""
    if not cr.baseline:
        return []
    done = cr.sm[cr.sm["status"] == "completed"]
    have = set(zip(rel["dx"], rel["label"])) if not rel.empty else set()
    base = done[done["label"] == cr.baseline]
    cell = done["cell"] if "cell" in done.columns else pd.Series("", index=done.index)
    why = []
    for (dx, label), g in done.groupby(["dx", "label"], sort=False):
        if (dx, label) in have or label == cr.baseline:
            continue
        same_cell = base[cell.reindex(base.index).isin(set(cell.loc[g.index]))]
        if same_cell.empty:
            reason = f"no completed run of {md.code(cr.baseline)} in its cell"
        elif "invocation" in done.columns and not set(same_cell["invocation"]) & set(g["invocation"]):
            reason = ("its baseline ran in another invocation (a suite extended by --shifter, "
                      "two suites in one folder): ratios are never taken across commands")
        else:
            reason = "its baseline ran on another host"
        why.append(f"{md.code(label)} at dx = {dx:g}: {reason}")
    return why


def _busy_note(rel: pd.DataFrame) -> str:
    if rel.empty:
        return ""
    marks = [f"{md.code(r.label)} at dx = {r.dx:g}" for r in rel.itertuples()
             if r.spread_warning or r.busy_runs]
    return ("**Not trustworthy as they stand** (a busy machine or repetitions that disagree): "
            + ", ".join(marks) + ".\n\n") if marks else ""


def phase_table(sm: pd.DataFrame) -> pd.DataFrame:
    """Median milliseconds per step of each timed phase, per method and dx."""
    cols = [c for c in sm.columns if c.startswith("phase_") and c.endswith("_s")]
    rows = []
    for (dx, label), g in sm[sm["status"] == "completed"].groupby(["dx", "label"], sort=False):
        per_step = g[cols].div(g["n_steps"], axis=0).median() * 1e3
        rows.append({"dx": dx, "label": label,
                     **{c[len("phase_"):-2]: per_step[c] for c in cols if per_step[c] == per_step[c]},
                     "total": (g["wall_s"] / g["n_steps"]).median() * 1e3,
                     "pair_interactions_per_s": g["pair_interactions_per_s"].median()
                     if "pair_interactions_per_s" in g else np.nan})
    return pd.DataFrame(rows)


def scaling_table(sm: pd.DataFrame) -> pd.DataFrame:
    """Wall time per step against particle count, per method (median over repetitions),
    with ns per particle-step (constant when the cost is linear in N) and the exponent of
    a log-log fit of ms/step against N over the method's resolutions."""
    done = sm[sm["status"] == "completed"]
    rows = []
    for label, g in done.groupby("label", sort=False):
        per = g.groupby("n_particles").apply(
            lambda r: (r["wall_s"] / r["n_steps"]).median(), include_groups=False)
        exponent = (np.polyfit(np.log(per.index.to_numpy(float)), np.log(per.to_numpy()), 1)[0]
                    if len(per) >= 2 else np.nan)
        peak = (g.groupby("n_particles")["peak_rss_bytes"].median()
                if "peak_rss_bytes" in g.columns else None)
        # bytes per added particle between neighbouring resolutions: what the method's arrays
        # cost, free of the process's fixed part and of memory earlier runs left resident
        marginal = peak.diff() / peak.index.to_series().diff() if peak is not None else None
        for n, sec in per.items():
            row = {"label": label, "n_particles": int(n), "ms_per_step": 1e3 * sec,
                   "ns_per_particle_step": 1e9 * sec / n, "exponent": exponent}
            if peak is not None:
                row["peak_rss_MiB"] = peak.loc[n] / 2 ** 20
                row["bytes_per_added_particle"] = marginal.loc[n]
            rows.append(row)
    return pd.DataFrame(rows)


# -- Markdown ------------------------------------------------------------------------------------

def _cell(value, relative: bool = False, signed: bool = False) -> str:
    if isinstance(value, str):
        return md.text(value)
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    if isinstance(value, (bool, np.bool_)):
        return str(bool(value))
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if relative:
        return f"{100 * value:+.2f} %" if signed else f"{100 * value:.2f} %"
    return f"{value:.4g}"


def _markdown(df: pd.DataFrame, empty: str) -> str:
    if df.empty:
        return f"({empty})\n"
    return df.map(_cell).to_markdown(index=False) + "\n"


def _reading_header(cr: CaseReport, r: Reading) -> str:
    m = cr.metric(r.metric)
    unit = "%" if m.relative else m.unit
    return md.text(r.label + (f" [{unit}]" if unit not in ("-", "") else ""))


def accuracy_markdown(cr: CaseReport, acc: pd.DataFrame) -> str:
    """The accuracy table as Markdown: one row per method and dx, then the references."""
    if acc.empty:
        return "(no runs)\n"
    readings = cr.readings()
    comps = list(cr.cls.comparisons) if cr.cls is not None else []
    signed = {r.key: bool((acc[r.key] < 0).any()) for r in readings if r.key in acc}
    header = (["dx", "method", "status"] + [_reading_header(cr, r) for r in readings]
              + [md.text(f"{c.name} [%]") for c in comps] + ["moved per step, mean / max", "rel. CPU"])
    lines = []
    for (dx, label), g in acc.groupby(["dx", "label"], sort=False):
        r0 = g.iloc[0]  # repetitions give the same physics; CPU is their median
        cells = [f"{dx:g}", md.code(label), md.text("/".join(sorted(set(map(str, g["status"])))))]
        cells += [_cell(r0.get(r.key, math.nan), cr.metric(r.metric).relative, signed.get(r.key))
                  for r in readings]
        cells += [_cell(r0.get(c.name, math.nan), True, True) for c in comps]
        cells.append(f"{_cell(r0['flagged_mean'], True)} / {_cell(r0['flagged_max'], True)}")
        cells.append(_cell(g[RELATIVE_CPU].median()))
        lines.append(cells)
    for ref in (cr.cls.references if cr.cls is not None else ()):
        v = ref.values
        cells = [f"{ref.dx:g}" if ref.dx is not None else "", f"{md.text(ref.label)} ¹", "reference"]
        cells += [_cell(v.get(r.key, ""), cr.metric(r.metric).relative) for r in readings]
        cells += [_cell(v.get(c.name, ""), True, True) for c in comps]
        cells += [_cell(v.get("flagged_mean", ""), True), _cell(v.get(RELATIVE_CPU, ""))]
        lines.append(cells)
    table = pd.DataFrame(lines, columns=header).to_markdown(index=False) + "\n"
    return table


def _readings_text(cr: CaseReport, acc: pd.DataFrame) -> str:
    """Column meanings, and why cells are empty when runs ended before the instants read."""
    parts = []
    for name in dict.fromkeys(r.metric for r in cr.readings()):  # once per metric
        m = cr.metric(name)
        parts.append(f"* {md.code(name)}: {md.text(m.doc or 'as measured by the case')}"
                     + (f" (exact: {md.code(m.exact)})" if m.exact else ""))
    for c in (cr.cls.comparisons if cr.cls is not None else ()):
        parts.append(f"* {md.code(c.name)}: {md.text(c.doc or '')} 1 - \\|{md.text(c.reading.key)}\\| "
                     f"/ \\|same of {md.code(c.reference)}\\| at the same dx")
    parts.append("* moved per step: share of particles the shifter displaced per step (mean "
                 "over the steps, and the largest single step's); rel. CPU: cpu_s over the "
                 f"cpu_s of {md.code(cr.baseline or '')} in the same cell (dx, repetition) and command, "
                 "median over the repetitions" if cr.baseline else
                 "* rel. CPU: no baseline method in these runs")
    missing = sorted({r.t for r in cr.readings() if r.t is not None
                      and r.key in acc and acc[r.key].isna().any()})
    if missing and not acc.empty:
        reached = acc["t_reached"].max()
        parts.append(f"\n**Empty cells:** runs that stopped at t = {reached:g} s or earlier, before "
                     f"the instant(s) the table reads ({', '.join(f'{t:g} s' for t in missing)}); "
                     "run to a later `t_end` to fill them.")
    refs = cr.cls.references if cr.cls is not None else ()
    if refs:
        sources = {}
        for r in refs:
            sources.setdefault(r.source, []).append(r.label)
        parts.append("\n¹ " + "; ".join(md.text(f"{', '.join(labels)}: {source}")
                                         for source, labels in sources.items()))
    if cr.cls is None:
        parts.append(f"\nCase {md.code(cr.case)} is not registered where this report was made: every "
                     "numeric column is read at the end of the run.")
    return "\n".join(parts) + "\n"


# -- figures -------------------------------------------------------------------------------------

def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _groups(cr: CaseReport) -> dict[str, list[Metric]]:
    """Figure name -> metrics drawn in it: the declared groups (a declared metric without
    one is a figure of its own), then one figure per undeclared numeric column, then the
    runner's diagnostics."""
    present = set(cr.ts.columns)
    groups: dict[str, list[Metric]] = {}
    declared = {m.name for m in cr.declared.metrics}
    for m in cr.declared.metrics:
        if m.name in present:
            groups.setdefault(m.group or m.name, []).append(m)
    for name in numeric_metrics(cr.ts):
        if name not in declared and not any(m.exact == name for m in cr.declared.metrics):
            groups[name] = [Metric(name)]
    for m in DIAGNOSTICS:
        if m.group and m.name in present:
            groups.setdefault(m.group, []).append(m)
    return groups


def _slug(text: str) -> str:
    return "".join(ch if ch.isalnum() else "_" for ch in text).strip("_").lower()


def _mark_instants(ax, instants) -> None:
    """Dotted vertical lines at the instants the tables read (named once, in the legend)."""
    lo, hi = ax.get_xlim()
    for t in instants:
        if lo <= t <= hi:
            ax.axvline(t, color="0.4", lw=0.8, ls=":")


def _axis_label(m: Metric, width: int = 40) -> str:
    """A metric's axis label: the first clause of its doc without a closing remark in
    brackets (else its name) and the unit, wrapped onto lines of ``width`` characters rather
    than cut."""
    import textwrap
    unit = "%" if m.relative else m.unit
    text = re.sub(r"\s*\([^()]*\)$", "", m.doc.split(";")[0].strip()) or m.name
    return "\n".join(textwrap.wrap(text + (f" [{unit}]" if unit not in ("-", "") else ""),
                                    width, break_long_words=False))


def _running_mean(values: np.ndarray, window: int) -> np.ndarray:
    return pd.Series(values).rolling(window, center=True, min_periods=1).mean().to_numpy()


def method_colors(labels) -> dict[str, tuple]:
    """One colour per method label, the same in every figure of a report."""
    import matplotlib
    cmap = matplotlib.colormaps["tab10"]
    return {label: cmap(k % 10) for k, label in enumerate(dict.fromkeys(labels))}


def timeseries_figures(cr: CaseReport) -> None:
    """One figure per group of metrics: a row per metric (its doc and unit on the axis), a
    column per resolution, one colour per method everywhere; the exact or reference curve in
    the same axes; a noisy signal (Metric.smooth) drawn light with its running mean; the
    instants the accuracy table reads dotted."""
    from matplotlib.lines import Line2D
    plt = _plt()
    colors = method_colors(cr.sm["label"])
    instants = sorted({r.t for r in cr.readings() if r.t is not None})
    resolutions = sorted(cr.sm["dx"].unique(), reverse=True)
    runs, first = {}, {}  # (dx, label) -> rows / summary row of its first repetition
    for _, srow in cr.sm.iterrows():
        runs.setdefault((srow["dx"], srow["label"]),
                        cr.ts[cr.ts["run_id"] == srow["run_id"]].sort_values("t"))
        first.setdefault((srow["dx"], srow["label"]), srow)
    for group, metrics in _groups(cr).items():
        nrow, ncol = len(metrics), len(resolutions)
        fig, axes = plt.subplots(nrow, ncol, figsize=(max(8.5, 2.0 + 4.2 * ncol), 0.8 + 2.9 * nrow),
                                 squeeze=False, sharex=True, sharey="row", layout="constrained")
        drew_exact = smoothed = limited = False
        for row, m in enumerate(metrics):
            scale = 100.0 if m.relative else 1.0
            exact = m.exact if m.exact and m.exact in cr.ts.columns else None
            for col, dx in enumerate(resolutions):
                ax = axes[row, col]
                here = [(lab, g) for (d, lab), g in runs.items() if d == dx and m.name in g]
                if exact is not None and here:  # from the longest run at this dx
                    g = max((g for _, g in here), key=lambda g: g["t"].max())
                    ax.plot(g["t"], scale * g[exact], color="k", lw=2.6, alpha=0.3)
                    drew_exact = "reference" if "reference" in exact else "exact"
                for lab, g in here:
                    y = scale * g[m.name].to_numpy(dtype=float)
                    if m.smooth and len(y) > m.smooth:
                        ax.plot(g["t"], y, color=colors[lab], lw=0.6, alpha=0.25)
                        y = _running_mean(y, m.smooth)
                        smoothed = True
                    ax.plot(g["t"], y, color=colors[lab], lw=1.1)
                    bound = float(first[dx, lab].get(m.limit, np.nan)) if m.limit else np.nan
                    if np.isfinite(bound):
                        ax.axhline(scale * bound, color=colors[lab], lw=0.9, ls="--")
                        limited = True
                if m.relative and m.lower_is_better:
                    ax.axhline(0.0, color="k", lw=0.5)
                _mark_instants(ax, instants)
                if row == 0:
                    ax.set_title(f"dx = {dx:g} m" if ncol > 1 else "", fontsize=9)
                if col == 0:
                    ax.set_ylabel(_axis_label(m), fontsize=8)
                if row == nrow - 1:
                    ax.set_xlabel("t [s]")
            if nrow > 1:
                axes[row, -1].annotate(m.name, (1.0, 1.0), xycoords="axes fraction",
                                       xytext=(-3, -3), textcoords="offset points", ha="right",
                                       va="top", fontsize=7, color="0.35")
        fig.suptitle(f"{cr.case}: {group}", fontsize=10, x=0.02, ha="left")
        labels = list(dict.fromkeys(lab for (_, lab) in runs))
        handles = [Line2D([], [], color=colors[lab], lw=1.5, label=lab) for lab in labels]
        if drew_exact:
            handles.append(Line2D([], [], color="k", lw=2.6, alpha=0.3, label=drew_exact))
        if smoothed:
            handles.append(Line2D([], [], color="0.5", lw=0.6, alpha=0.4,
                                  label="raw samples (bold: running mean)"))
        if limited:
            handles.append(Line2D([], [], color="0.4", lw=0.9, ls="--",
                                  label="dashed: the method's bound (its cap)"))
        if instants:
            handles.append(Line2D([], [], color="0.4", lw=0.8, ls=":", label="read by the tables: "
                                  + ", ".join(f"{t:g} s" for t in instants)))
        fig.legend(handles=handles, loc="outside right upper", fontsize=7, frameon=False)
        cr.save(fig, f"timeseries_{_slug(group)}")


def snapshot_instants(cr: CaseReport) -> list[float]:
    """The instants with particle snapshots in the results folder (from their keys)."""
    found = set()
    for run_id in cr.sm["run_id"]:
        path = cr.source(run_id) / results.SNAPSHOTS / f"{run_id}.npz"
        if path.exists():
            try:
                found |= set(results.snapshot_times(path))
            except results.DamagedTable as exc:
                if str(exc) not in cr.notes:
                    cr.notes.append(str(exc))
    return sorted(found)


def particle_figures(cr: CaseReport) -> None:
    """Per instant and dx: one panel per method, the same axis limits in every panel, the
    exact shape overlaid where the case gives one; free surface red, within 2h of it grey,
    interior blue, wall particles dark grey squares."""
    from matplotlib.lines import Line2D
    plt = _plt()
    for t in snapshot_instants(cr):
        for dx, g in cr.sm.groupby("dx", sort=True):
            panels = []
            for label, runs in g.groupby("label", sort=False):
                for run_id in runs["run_id"]:
                    snap = cr.snapshot(run_id, t)
                    if snap is not None:
                        panels.append((label, run_id, snap))
                        break
            if not panels:
                continue
            # the fluid's extent and a margin: walls beyond it (a tall closed tank) would
            # shrink the particles to dots
            xs = np.concatenate([p[2]["x"] for p in panels])
            ys = np.concatenate([p[2]["y"] for p in panels])
            pad = max(4.0 * dx, 0.03 * max(np.ptp(xs), np.ptp(ys)))
            xlim, ylim = (xs.min() - pad, xs.max() + pad), (ys.min() - pad, ys.max() + pad)
            case = cr.instance(panels[0][1])
            window = case.snapshot_window(t) if case is not None else None
            if window is not None:
                xlim, ylim = window[:2], window[2:]
            aspect = (ylim[1] - ylim[0]) / max(xlim[1] - xlim[0], 1e-12)
            ncol = 1 if aspect < 0.3 else min(len(panels), 3)  # flat views stack
            nrow = math.ceil(len(panels) / ncol)
            width = 3.6 * ncol if ncol > 1 else 9.0
            fig, axes = plt.subplots(nrow, ncol, figsize=(width, min(width / ncol * aspect, 9) * nrow
                                                          + 0.9),
                                     squeeze=False, sharex=True, sharey=True, layout="constrained")
            size = max(0.15, 3000.0 / panels[0][2]["x"].size)
            drew_outline = drew_walls = False
            for ax, (label, run_id, snap) in zip(axes.flat, panels):
                if "wall_x" in snap:
                    ax.scatter(snap["wall_x"], snap["wall_y"], s=size, c="0.2", lw=0, marker="s")
                    drew_walls = True
                fs, near = snap["free_surface"], snap["near_surface"]
                inner = ~fs & ~near
                for mask, color in ((inner, "tab:blue"), (near, "0.55"), (fs, "tab:red")):
                    ax.scatter(snap["x"][mask], snap["y"][mask], s=size, c=color, lw=0)
                case = cr.instance(run_id)
                outline = case.exact_outline(t) if case is not None else None
                if outline is not None:
                    ax.plot(outline[0], outline[1], "k-", lw=0.8)
                    drew_outline = True
                ax.set(xlim=xlim, ylim=ylim, aspect="equal", title=label)
                ax.title.set_fontsize(9)
            for ax in axes.flat[len(panels):]:
                ax.set_visible(False)
            for ax in axes[-1]:
                ax.set_xlabel("x [m]")
            for ax in axes[:, 0]:
                ax.set_ylabel("y [m]")
            handles = [Line2D([], [], ls="", marker="o", color=c, label=lab) for c, lab in
                       (("tab:red", "free surface"), ("0.55", "within 2h of it"),
                        ("tab:blue", "interior"))]
            if drew_outline:
                handles.append(Line2D([], [], color="k", lw=0.8, label="exact shape"))
            if drew_walls:
                handles.append(Line2D([], [], ls="", marker="s", color="0.2", label="wall"))
            fig.legend(handles=handles, loc="outside lower center", ncol=len(handles), fontsize=8,
                       frameon=False)
            fig.suptitle(f"{cr.case}: particles at t = {t:g} s, dx = {dx:g} m", fontsize=10)
            cr.save(fig, f"particles_t{t:g}_dx{dx:g}")
            for name in cr.particle_fields:
                _field_figure(cr, name, t, dx, panels, xlim, ylim, nrow, ncol, width, aspect, size)


#: the fields ``--particle-field`` colours particles by: (label, values from a snapshot)
PARTICLE_FIELDS = {
    "speed": ("|u| [m/s]", lambda snap, dx: snap.get("speed")),
    "p": ("p [Pa]", lambda snap, dx: snap.get("p")),
    "shift": ("|shift| of the last step [dx]",
              lambda snap, dx: np.hypot(snap["shift_x"], snap["shift_y"]) / dx
              if "shift_x" in snap else np.zeros_like(snap["x"])),
}


def _field_figure(cr, name, t, dx, panels, xlim, ylim, nrow, ncol, width, aspect, size) -> None:
    """The particles of one instant and dx coloured by a field, one colour scale for all."""
    plt = _plt()
    label, get = PARTICLE_FIELDS[name]
    values = [get(snap, dx) for _, _, snap in panels]
    if any(v is None for v in values):  # snapshots written before the field existed
        cr.notes.append(f"particle field '{name}' is not in the snapshots at t = {t:g} s")
        return
    both = np.concatenate(values)
    lo, hi = np.nanpercentile(both, [1, 99]) if both.size else (0.0, 1.0)
    fig, axes = plt.subplots(nrow, ncol, figsize=(width, min(width / ncol * aspect, 9) * nrow
                                                  + 0.9),
                             squeeze=False, sharex=True, sharey=True, layout="constrained")
    for ax, (lab, _, snap), v in zip(axes.flat, panels, values):
        if "wall_x" in snap:
            ax.scatter(snap["wall_x"], snap["wall_y"], s=size, c="0.2", lw=0, marker="s")
        art = ax.scatter(snap["x"], snap["y"], s=size, c=v, cmap="viridis", vmin=lo, vmax=hi,
                         lw=0)
        ax.set(xlim=xlim, ylim=ylim, aspect="equal", title=lab)
        ax.title.set_fontsize(9)
    for ax in axes.flat[len(panels):]:
        ax.set_visible(False)
    fig.colorbar(art, ax=axes, label=label + " (1-99 % range)", shrink=0.8)
    fig.suptitle(f"{cr.case}: {name} at t = {t:g} s, dx = {dx:g} m", fontsize=10)
    cr.save(fig, f"particles_{name}_t{t:g}_dx{dx:g}")


def _relative_cpu_figure(cr: CaseReport, rel: pd.DataFrame) -> None:
    """Relative CPU per method and dx (median, min-max whiskers), and the published values
    of the case's references beside them (hatched)."""
    if rel.empty:
        return
    plt = _plt()
    colors = method_colors(cr.sm["label"])
    resolutions = sorted(rel["dx"].unique(), reverse=True)
    labels = list(dict.fromkeys(rel["label"]))
    refs = {r.shifter: r for r in (cr.cls.references if cr.cls is not None else ())
            if RELATIVE_CPU in r.values and isinstance(r.values[RELATIVE_CPU], (int, float))}
    bars = len(resolutions) + (1 if refs else 0)
    width = 0.8 / bars
    fig, ax = plt.subplots(figsize=(2.5 + 1.1 * len(labels) * bars / 2, 4), layout="constrained")
    x = np.arange(len(labels))
    for k, dx in enumerate(resolutions):
        g = rel[rel["dx"] == dx].set_index("label").reindex(labels)
        med = g[RELATIVE_CPU].to_numpy(float)
        err = np.vstack([med - g["relative_cpu_min"].to_numpy(float),
                         g["relative_cpu_max"].to_numpy(float) - med])
        ax.bar(x + (k - (bars - 1) / 2) * width, med, width, yerr=err, capsize=2,
               color=[colors[lab] for lab in labels], alpha=0.45 + 0.5 * k / max(bars - 1, 1),
               label=f"measured, dx = {dx:g} m")
    if refs:
        vals = [refs[lab].values[RELATIVE_CPU] if lab in refs else np.nan for lab in labels]
        ax.bar(x + (bars - 1 - (bars - 1) / 2) * width, vals, width, color="white",
               edgecolor="k", hatch="//", label="published (" + "; ".join(
                   dict.fromkeys(r.source.split(",")[0] for r in refs.values())) + ")")
    ax.axhline(1.0, color="k", lw=0.6)
    ax.set_xticks(x, labels, rotation=20, ha="right", fontsize=8)
    ax.set(ylabel=f"CPU time / CPU time of {cr.baseline}", title=f"{cr.case}: relative CPU time")
    ax.legend(fontsize=7, frameon=False)
    cr.save(fig, "relative_cpu")


def pareto_front(points: list[tuple[float, float]]) -> list[int]:
    """Indices of the points (cost, error) no other point beats in both (lower is better), in
    increasing cost."""
    order = sorted(range(len(points)), key=lambda k: (points[k][0], points[k][1]))
    front, best = [], math.inf
    for k in order:
        if points[k][1] < best:
            front.append(k)
            best = points[k][1]
    return front


def _pareto_figure(cr: CaseReport) -> None:
    """Per headline of the case: its magnitude against the relative CPU, a point per method
    at the finest resolution, the front (no method both cheaper and better) drawn."""
    from shiftbench import scorecard
    if cr.cls is None or not cr.cls.headlines or cr.accuracy is None:
        return
    rows = pd.DataFrame(scorecard.headline_rows(cr.case, cr.cls.headlines, cr.metric,
                                                cr.accuracy))
    if rows.empty:
        return
    rows = rows[(rows["dx"] == rows["dx"].min()) & rows["value"].map(math.isfinite)
                & rows[RELATIVE_CPU].map(math.isfinite)]
    headlines = [h for h in dict.fromkeys(rows["headline"])
                 if rows.loc[rows["headline"] == h, "lower_is_better"].iloc[0]]
    if not headlines:
        return
    plt = _plt()
    colors = method_colors(cr.sm["label"])
    fig, axes = plt.subplots(1, len(headlines), figsize=(4.6 * len(headlines), 4.0),
                             layout="constrained", squeeze=False)
    for ax, h in zip(axes[0], headlines):
        g = rows[rows["headline"] == h]
        scale = 100.0 if g["relative"].iloc[0] else 1.0
        points = [(c, abs(v) * scale) for c, v in zip(g[RELATIVE_CPU], g["value"])]
        for (c, v), label, busy in zip(points, g["label"], g["busy"]):
            color = colors.get(label, "k")  # hollow: a CPU time from a busy machine
            ax.scatter(c, v, s=28, zorder=3, edgecolors=color,
                       facecolors="none" if busy else color)
            ax.annotate(label, (c, v), fontsize=7, xytext=(3, 3), textcoords="offset points")
        front = [points[k] for k in pareto_front(points)]
        front.append((max(c for c, _ in points), front[-1][1]))  # held to the dearest method
        ax.step([p[0] for p in front], [p[1] for p in front], where="post", color="0.4",
                lw=0.9, ls="--", label="front: none both cheaper and better")
        errors = [v for _, v in points if v > 0]
        if errors and max(errors) > 20 * min(errors):  # one broken method must not flatten the rest
            ax.set_yscale("log")
        unit = "%" if scale == 100.0 else str(g["unit"].iloc[0] or "")
        ax.set(xlabel=f"CPU time / CPU time of {cr.baseline}",
               ylabel=f"|{h}|" + (f" [{unit}]" if unit not in ("", "-") else ""),
               title=f"dx = {g['dx'].iloc[0]:g}")
        ax.legend(fontsize=7, frameon=False)
    busy = " (hollow: CPU time taken on a busy machine)" if rows["busy"].any() else ""
    fig.suptitle(f"{cr.case}: error against cost (lower left is better){busy}", fontsize=10)
    cr.save(fig, "pareto")


def _convergence_figure(cr: CaseReport, acc: pd.DataFrame) -> None:
    """|reading| against dx, log-log, one line per method, for the case's headlines (else its
    first readings) when the results hold two resolutions or more."""
    if acc.empty or acc["dx"].nunique() < 2:
        return
    plt = _plt()
    colors = method_colors(cr.sm["label"])
    readings = list(cr.cls.headlines) if cr.cls is not None and cr.cls.headlines else \
        cr.readings()[:3]
    readings = [r for r in readings if r.key in acc]
    if not readings:
        return
    fig, axes = plt.subplots(1, len(readings), figsize=(1.5 + 4.0 * len(readings), 3.8),
                             squeeze=False, layout="constrained")
    for ax, r in zip(axes[0], readings):
        m = cr.metric(r.metric)
        for label, g in acc.groupby("label", sort=False):
            g = g.groupby("dx")[r.key].median().dropna()
            g = g[g != 0]
            if len(g):
                ax.loglog(g.index, np.abs(g.to_numpy()) * (100 if m.relative else 1), "o-",
                          color=colors[label], lw=1, ms=4, label=label)
        ax.set(xlabel="dx [m]", ylabel=f"|{r.metric}|" + (" [%]" if m.relative else
                                                         f" [{m.unit}]" if m.unit != "-" else ""),
               title=_reading_header(cr, r), )
        ax.title.set_fontsize(8)
    fig.legend(*axes[0, 0].get_legend_handles_labels(), loc="outside right upper", fontsize=7,
               frameon=False)
    fig.suptitle(f"{cr.case}: error against resolution", fontsize=10)
    cr.save(fig, "convergence")


def _scaling_figure(cr: CaseReport, scal: pd.DataFrame) -> None:
    """ms per step against N, log-log, with a slope-1 guide; ns per particle-step."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), layout="constrained")
    for label, g in scal.groupby("label", sort=False):
        axes[0].loglog(g["n_particles"], g["ms_per_step"], "o-", lw=1, ms=4,
                       label=f"{label} (N^{g['exponent'].iloc[0]:.2f})")
        axes[1].semilogx(g["n_particles"], g["ns_per_particle_step"], "o-", lw=1, ms=4, label=label)
    n = np.array([scal["n_particles"].min(), scal["n_particles"].max()], float)
    first = scal.iloc[scal["n_particles"].argmin()]
    axes[0].loglog(n, first["ms_per_step"] * n / n[0], "k:", lw=0.8, label="linear in N")
    axes[0].set(xlabel="particles N", ylabel="wall time per step [ms]", title="cost per step")
    axes[1].set(xlabel="particles N", ylabel="wall time per particle-step [ns]", ylim=(0, None),
                title="cost per particle (flat = linear scaling)")
    fig.legend(*axes[0].get_legend_handles_labels(), loc="outside right upper", fontsize=7,
               frameon=False)
    cr.save(fig, "cost_per_step_vs_particles")


# -- the report ----------------------------------------------------------------------------------

def _case_report(cr: CaseReport) -> str:
    """Write one case's tables and figures into cr.out; returns its index section."""
    out = cr.out
    acc = cr.accuracy = accuracy_table(cr)
    acc.to_csv(out / "accuracy.csv", index=False)
    (out / "accuracy.md").write_text(
        f"# Accuracy: {md.text(cr.case)}\n\nOne row per method and dx (repetitions give the same "
        "numbers; CPU is their median).\n\n" + accuracy_markdown(cr, acc) + "\n"
        + _readings_text(cr, acc))
    rel = relative_cpu_table(cr)
    rel.to_csv(out / "relative_cpu.csv", index=False)
    phases = phase_table(cr.sm)
    phases.to_csv(out / "phases.csv", index=False)
    refs = [r for r in (cr.cls.references if cr.cls is not None else ())
            if RELATIVE_CPU in r.values]
    ref_note = ("Column `reference`: " + ", ".join(
        f"{md.text(r.label)} {_cell(r.values[RELATIVE_CPU])}" + (f" at dx = {r.dx:g}" if r.dx else "")
        for r in refs) + " (" + "; ".join(dict.fromkeys(md.text(r.source) for r in refs)) + ").\n\n"
        ) if refs else ""
    lost = missing_ratios(cr, rel)
    missing = ("**No relative CPU time** (rerun the cell with its baseline in one command, "
               "e.g. `shiftbench suite ... --force`; docs/usage.md, \"Relative CPU time\"): "
               + "; ".join(lost) + ".\n\n") if lost else ""
    cr.notes += [f"no relative CPU time for {len(lost)} method(s) and dx: see relative_cpu.md"] if lost else []
    (out / "relative_cpu.md").write_text(
        f"# Relative CPU time: {md.text(cr.case)}\n\nEach ratio cpu_s / cpu_s({md.code(cr.baseline or '')}) is "
        "taken inside one cell (all methods of one parameter set and repetition, run "
        "one after the other on one machine in one job) and never across hosts; the table "
        "gives the median over cells (repetitions), min–max in the spread columns. "
        f"`spread_warning`: the repetitions spread by more than {SPREAD_WARN:.0%}; "
        "`busy_runs`: runs (and their baselines) during which the load average exceeded the "
        "cores in use. Numba compilation excluded and shown apart."
        + (" `relative_instructions`: the same ratio of instructions per step counted by "
           "valgrind over each configuration's first `instructions_steps` steps (one "
           "thread, code compiled for AVX2; docs/usage.md, \"Instruction counts\"): a cost "
           "the machine's load cannot change, of the start of the run only."
           if "relative_instructions" in rel.columns else "") + "\n\n" + _busy_note(rel)
        + ref_note + missing
        + _markdown(rel, f"no completed runs of the baseline {md.code(cr.baseline or '')} at the same dx"
                    if cr.baseline else "no baseline method: pass --baseline NAME")
        + "\n## Where the time goes (ms per step, median over repetitions)\n\n"
        + _markdown(phases, "no completed runs"))
    tables = ["[Accuracy](accuracy.md)", "[Relative CPU time](relative_cpu.md)"]
    if cr.formats:  # no formats: tables only (--no-figures), most of a report's time saved
        timeseries_figures(cr)
        particle_figures(cr)
        _relative_cpu_figure(cr, rel)
        _convergence_figure(cr, acc)
        _pareto_figure(cr)
    if cr.sm["n_particles"].nunique() >= 3:
        scal = scaling_table(cr.sm)
        scal.to_csv(out / "scaling.csv", index=False)
        (out / "scaling.md").write_text(
            f"# Cost per step against particle count: {md.text(cr.case)}\n\nWall time per step (solver + "
            "shifting, compilation excluded), median over repetitions; exponent = slope of a "
            "log-log fit of ms/step against N. Memory: `peak_rss_MiB`, the process's peak "
            "resident memory during the run (interpreter, libraries and compiled code included); "
            "`bytes_per_added_particle`, the growth of that peak from the next coarser "
            "resolution over the particles added: the method's cost per particle.\n\n"
            + _markdown(scal, "no completed runs"))
        if cr.formats:
            _scaling_figure(cr, scal)
        tables.append("[Scaling](scaling.md)")
    if cr.cls is not None:
        hooks = [(cr.cls.report_tables, "tables")]
        if cr.formats:
            hooks.append((cr.cls.report_figures, "figures"))
        for hook, what in hooks:
            try:
                hook(cr)
            except Exception as exc:  # a case's own part must not cost the rest of the report
                cr.notes.append(f"the case's own {what} failed: {type(exc).__name__}: {exc}")
    tables += [f"[{md.text(title)}]({name}.md)" for name, title in cr.tables]
    return tables


def _relative(path: Path, start: Path) -> str:
    try:
        return os.path.relpath(path, start)
    except ValueError:
        return Path(path).name


def _command(command: str, out: Path) -> str:
    return " ".join(_relative(Path(tok), out) if os.path.isabs(tok) else tok
                    for tok in command.split())


def _machine(sm: pd.DataFrame) -> str:
    if "cpu_model" in sm.columns:
        models = sorted(set(sm["cpu_model"].astype(str)))
        cores = sorted(set(sm["cpu_count"].astype(int)))
        return f"{'; '.join(models)}, {'/'.join(map(str, cores))} cores"
    from shiftbench.provenance import cpu_model
    return f"{cpu_model()}, {os.cpu_count()} cores (this machine; the tables do not record it)"


#: the summary column naming the results folder of a run, when a report reads several
SOURCE = "_results_dir"


def _load_all(folders: list[Path], note=None) -> tuple[pd.DataFrame, pd.DataFrame, dict]:
    """The tables of several results folders as one (each run keeps its folder in the
    SOURCE column; a run id found in two folders is taken from the first, with a note)."""
    parts, invocations = [], []
    seen: set[str] = set()
    for folder in folders:
        ts, sm, meta = results.load(folder)
        again = set(sm["run_id"]) & seen
        if again and note is not None:
            note(f"{len(again)} run(s) of {folder} are also in an earlier folder: taken from "
                 "there")
        sm = sm[~sm["run_id"].isin(again)].assign(**{SOURCE: str(folder)})
        parts.append((ts[ts["run_id"].isin(set(sm["run_id"]))], sm))
        seen |= set(sm["run_id"])
        invocations += meta.get("invocations", [])
    ts = pd.concat([p[0] for p in parts], ignore_index=True)
    sm = pd.concat([p[1] for p in parts], ignore_index=True)
    return ts, sm, {"invocations": invocations}



def build(results_dir, out: Path | None = None, registry=None, command: str = "",
          baseline: str | None = None, note=None, particle_fields=(),
          embed_figures: bool | None = None, pdf: bool = False,
          ranking_reference: Path | None = None, figures: bool = True) -> Path:
    """Write the report of results_dir (a folder, or a list of folders read as one) into out
    (default results_dir/report): one set of tables and figures per case (in a subfolder per
    case when there are several), the scorecard, index.md and index.html. ``baseline`` is the
    label relative CPU times divide by (default: the invocation's, else the no-op shifter's
    runs). ``note(text)`` is told of each case reported without its declarations (its plugin
    is not loaded here); ``embed_figures``: the figures inside index.html (True), linked (False) or
    inside when they total at most html_report.EMBED_LIMIT bytes (None);
    ``pdf``: every figure also as a PDF (vector) file; ``ranking_reference``: a scorecard.csv
    whose ranking each case's is compared with (scorecard.agreement); ``figures=False``: the
    tables and pages without any figure (a case's report_figures is not called)."""
    from shiftbench.provenance import versions
    folders = [Path(f) for f in (results_dir if isinstance(results_dir, (list, tuple))
                                 else [results_dir])]
    results_dir = folders[0]
    out = results.real_folder(Path(out) if out is not None else results_dir / "report")
    for folder in folders:
        results.check_report_columns(folder)
    ts, sm, meta = (results.load(results_dir) if len(folders) == 1
                    else _load_all(folders, note))
    sm = sm.assign(label=run_labels(sm, registry).values)
    by_run = dict(zip(sm["run_id"], sm["label"]))
    ts = ts.assign(label=[by_run.get(r, "?") for r in ts["run_id"]])
    if baseline is None:
        declared = [i.get("baseline") for i in meta.get("invocations", []) if i.get("baseline")]
        baseline = declared[-1] if declared else default_baseline(sm, registry)
    variant = case_variants(sm)
    cases = list(dict.fromkeys(variant))
    sections, reports = [], []
    for section in cases:
        csm = sm[variant == section].copy()
        case = csm["case"].iloc[0]
        curve = csm["label"]
        if csm["dx"].nunique() > 1:
            curve = [f"{lab} dx={dx:g}" for lab, dx in zip(csm["label"], csm["dx"])]
        csm["curve"] = list(curve)
        cts = ts[ts["run_id"].isin(set(csm["run_id"]))].merge(
            csm[["run_id", "curve"]], on="run_id", how="left")
        cls = None
        if registry is not None and case in registry.entries["cases"]:
            cls = registry.get("cases", case)
        elif note is not None:
            note(f"case '{case}' is not registered here (is its plugin loaded? --plugins-dir): "
                 "reported from the tables alone, without its units, readings and figures")
        folder = re.sub(r"[^A-Za-z0-9_.-]+", "_", section).strip("_")  # A0=100 -> A0_100
        where = results.real_folder(out / folder) if len(cases) > 1 else out
        cr = CaseReport(section, cls, cts, csm, results_dir, where, baseline,
                        particle_fields=tuple(particle_fields),
                        formats=(("png", "pdf") if pdf else ("png",)) if figures else ())
        tables = _case_report(cr)
        reports.append(cr)
        prefix = f"{folder}/" if len(cases) > 1 else ""
        sections.append(
            f"## {md.text(section)}\n\n" + (f"{md.text(cls.description)}\n\n" if cls is not None else
                                "(case not registered here: reported plainly)\n\n")
            + "".join(f"* {t.replace('](', '](' + prefix)}\n" for t in tables)
            + "".join(f"* note: {md.text(n)}\n" for n in cr.notes)
            + "\n" + "".join(f"![{md.text(f)}]({prefix}{f}.png)\n\n" for f in cr.figures))
    made_by = list(dict.fromkeys(_command(i["command"], out) for i in meta.get("invocations", [])
                                 if i.get("command")))  # paths relative to the report
    has_card = _scorecard(reports, out, made_by, ranking_reference)
    threads = sorted(set(sm["threads"])) if "threads" in sm else []
    (out / "index.md").write_text(
        "# shiftbench report\n\n"
        + ("* [Scorecard](scorecard.md): every case's headline readings, methods ranked\n"
           if has_card else "")
        + "* [index.html](index.html): this report as one web page\n"
        f"* results: {', '.join(md.code(_relative(f, out)) for f in folders)} (relative to this "
        "report)\n"
        f"* command: {md.code(_command(command, out))} (paths relative to this report)\n"
        f"* machine: {md.text(_machine(sm))}; numba threads {md.text(threads)}\n"
        + (f"* baseline of relative CPU times: {md.code(baseline)}\n" if baseline else
           "* baseline of relative CPU times: none (no run of the no-op shifter, and none "
           "named with --baseline): no relative CPU times\n")
        + f"* versions: {', '.join(f'{k} {v}' for k, v in versions().items())}\n\n"
        + "\n".join(sections))
    from shiftbench import html_report
    html_report.write(out, "shiftbench report", [
        (cr.case, cr.cls.description if cr.cls is not None else "(case not registered here)",
         cr.out, list(cr.figures), list(cr.tables)) for cr in reports], embed=embed_figures)
    return out


def _scorecard(reports: list[CaseReport], out: Path, made_by: list[str] | None = None,
               reference: Path | None = None) -> bool:
    """scorecard.md / .csv in ``out`` from the cases' headlines; False if none has any. With
    a ``reference`` scorecard.csv, each case's ranking is compared with it (agreement.csv and a
    section of scorecard.md)."""
    from shiftbench import scorecard
    parts = [pd.DataFrame(scorecard.headline_rows(cr.case, cr.cls.headlines, cr.metric,
                                                  cr.accuracy))
             for cr in reports if cr.cls is not None and cr.accuracy is not None]
    card = scorecard.card(parts)
    if card.empty:
        return False
    card.to_csv(out / "scorecard.csv", index=False)
    refs = {cr.case: list(cr.cls.references) for cr in reports if cr.cls is not None}
    text = scorecard.markdown(card, refs, made_by)
    if reference is not None:
        agree = scorecard.agreement(card, pd.read_csv(reference))
        agree.to_csv(out / "agreement.csv", index=False)
        text += "\n" + scorecard.agreement_markdown(agree, _relative(Path(reference).resolve(), out))
    (out / "scorecard.md").write_text(text)
    return True


def run_line(cls: type[Case] | None, rows: list[dict], summary: dict) -> str:
    """What ``shiftbench run`` prints after a run: status, size, cost, and the case's summary
    readings at the instants its accuracy table reads."""
    title = (f"{summary['case']} {summary.get('label', summary['shifter'])} dx "
             f"{summary['dx']:g} r{summary['repeat']}")
    head = (f"{title}: {summary['status']}, {summary['n_particles']} particles, "
            f"{summary['n_steps']} steps, wall {summary['wall_s']:.2f} s (compile "
            f"{summary['compile_s']:.1f} s)")
    if not rows:
        return head + (f": {summary['reason']}" if summary["reason"] else "")
    run = pd.DataFrame(rows)
    completed = summary["status"] == "completed"
    if cls is not None and cls.readings:
        names = cls.summary or tuple(dict.fromkeys(r.metric for r in cls.readings))[:3]
        readings = [next(r for r in cls.readings if r.metric == n) for n in names
                    if any(r.metric == n for r in cls.readings)]
    else:
        readings = [Reading(m) for m in numeric_metrics(run)[:3]]
    parts = []
    for r in readings:
        m = cls.metric(r.metric) if cls is not None else Metric(r.metric)
        value = reading_value(run, r, completed)
        at = f"t = {r.t:g} s" if r.t is not None else f"t = {run['t'].iloc[-1]:g} s"
        if math.isnan(value) and r.metric in run.columns:  # the run ended before the instant
            last = run.iloc[-1]
            wanted = at if r.t is not None else f"t_end = {summary['t_end']:g} s"
            parts.append(f"{r.metric} @ t = {last['t']:g} s (run end; the table reads {wanted}): "
                         f"{_cell(float(last[r.metric]), m.relative, last[r.metric] < 0)}")
        elif math.isnan(value):
            parts.append(f"{r.metric}: not measured")
        else:
            unit = "" if m.relative or m.unit in ("-", "") else f" {m.unit}"
            parts.append(f"{r.metric} @ {at}: {_cell(value, m.relative, value < 0)}{unit}")
    tail = f" ({summary['reason']})" if summary["reason"] else ""
    return head + (": " + "; ".join(parts) if parts else "") + tail
