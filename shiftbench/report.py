"""Reports from the result tables alone: Table II, the accuracy table and figures.

Everything here reads ``timeseries.parquet`` / ``summary.parquet`` (and the optional
``snapshots`` files); nothing reruns a simulation. Figures are written headless
(matplotlib Agg) as PNG and PDF.
"""
from __future__ import annotations

import json
import platform
from pathlib import Path

import numpy as np
import pandas as pd

from shiftbench import results

#: NIIPS paper, Table II (relative CPU time) and the text's accuracy claims
PAPER_TABLE2 = {"no_shifting": 1.0, "lniips": 1.36, "delta_plus": 1.10}
PAPER_AXIS_ERRORS = {"lniips": (0.022, 0.024)}
PAPER_DISSIPATION_IMPROVEMENT = {"lniips": 0.43}
T_PAPER = 15.687
T_END = 20.0


def run_labels(summary: pd.DataFrame, registry=None) -> pd.Series:
    """benchopt-style label per run: ``shifter[param=value,...]`` for non-default parameters."""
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


def _at(ts: pd.DataFrame, t: float) -> pd.DataFrame:
    sel = ts[np.isclose(ts["t"], t, rtol=0, atol=1e-9)]
    return sel.drop_duplicates("run_id", keep="last").set_index("run_id")


def accuracy_table(ts: pd.DataFrame, sm: pd.DataFrame, labels: pd.Series) -> pd.DataFrame:
    """One row per run: errors at the paper's instants, area/volume growth, flagged share, cost."""
    sm = sm.assign(label=labels.values).set_index("run_id")
    mid, end = _at(ts, T_PAPER), _at(ts, T_END)
    rows = []
    for run_id, s in sm.iterrows():
        run = ts[ts["run_id"] == run_id]
        m = mid.loc[run_id] if run_id in mid.index else None
        e = end.loc[run_id] if run_id in end.index else None
        rows.append({
            "run_id": run_id, "label": s["label"], "shifter": s["shifter"], "dx": s["dx"],
            "n_particles": s["n_particles"], "status": s["status"],
            "axis_error_a_15.687": m["axis_error_a"] if m is not None else np.nan,
            "axis_error_b_15.687": m["axis_error_b"] if m is not None else np.nan,
            "axis_error_a_extent_15.687": m["axis_error_a_extent"] if m is not None else np.nan,
            "axis_error_b_extent_15.687": m["axis_error_b_extent"] if m is not None else np.nan,
            "energy_error_20": e["mechanical_energy_error"] if e is not None else np.nan,
            "area_error_20": e["area_error"] if e is not None else np.nan,
            "volume_error_20": e["volume_error"] if e is not None else np.nan,
            "flagged_mean": run["flagged_fraction_mean"].iloc[1:].mean(),
            "flagged_max": run["flagged_fraction_mean"].iloc[1:].max(),
            "cpu_s": s["cpu_s"], "wall_s": s["wall_s"],
        })
    acc = pd.DataFrame(rows)
    # dissipation improvement over delta_plus at the same dx: 1 - |eps_E| / |eps_E(delta_plus)|
    ref = acc[acc["label"] == "delta_plus"].groupby("dx")["energy_error_20"].median()
    acc["dissipation_improvement_vs_delta_plus"] = [
        1.0 - abs(r["energy_error_20"]) / abs(ref[r["dx"]]) if r["dx"] in ref.index else np.nan
        for _, r in acc.iterrows()]
    base = acc[acc["label"] == "no_shifting"].groupby("dx")["cpu_s"].median()
    acc["relative_cpu"] = [r["cpu_s"] / base[r["dx"]] if r["dx"] in base.index else np.nan
                           for _, r in acc.iterrows()]
    return acc


def table2(sm: pd.DataFrame, labels: pd.Series) -> pd.DataFrame:
    """Relative CPU time per method and dx: median over repetitions, with min-max spread."""
    sm = sm.assign(label=labels.values)
    rows = []
    for dx, group in sm[sm["status"] == "completed"].groupby("dx"):
        base = group[group["label"] == "no_shifting"]
        if base.empty:
            continue
        base_cpu, base_wall = base["cpu_s"].median(), base["wall_s"].median()
        for label, g in group.groupby("label", sort=False):
            rel = g["cpu_s"] / base_cpu
            rows.append({
                "dx": dx, "label": label, "repeats": len(g), "relative_cpu": rel.median(),
                "relative_cpu_min": rel.min(), "relative_cpu_max": rel.max(),
                "relative_wall": g["wall_s"].median() / base_wall,
                "paper": PAPER_TABLE2.get(label, np.nan),
                "cpu_s": g["cpu_s"].median(), "wall_s": g["wall_s"].median(),
                "shift_wall_s": g["shift_wall_s"].median(), "compile_s": g["compile_s"].median(),
                "n_particles": int(g["n_particles"].iloc[0]), "n_steps": int(g["n_steps"].iloc[0]),
                "threads": int(g["threads"].iloc[0]),
            })
    return pd.DataFrame(rows)


def phase_table(sm: pd.DataFrame, labels: pd.Series) -> pd.DataFrame:
    """Median milliseconds per step of each timed phase, per method and dx."""
    sm = sm.assign(label=labels.values)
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


def scaling_table(sm: pd.DataFrame, labels: pd.Series) -> pd.DataFrame:
    """Wall time per step against particle count, per method (median over repetitions),
    with ns per particle-step (constant when the cost is linear in N) and the exponent of
    a log-log fit of ms/step against N over the method's resolutions."""
    sm = sm.assign(label=labels.values)
    done = sm[sm["status"] == "completed"]
    rows = []
    for label, g in done.groupby("label", sort=False):
        per = g.groupby("n_particles").apply(
            lambda r: (r["wall_s"] / r["n_steps"]).median(), include_groups=False)
        exponent = (np.polyfit(np.log(per.index.to_numpy(float)), np.log(per.to_numpy()), 1)[0]
                    if len(per) >= 2 else np.nan)
        for n, sec in per.items():
            rows.append({"label": label, "n_particles": int(n), "ms_per_step": 1e3 * sec,
                         "ns_per_particle_step": 1e9 * sec / n, "exponent": exponent})
    return pd.DataFrame(rows)


def _scaling_figure(scal: pd.DataFrame, out: Path) -> list[str]:
    """fig4: ms per step against N, log-log, with a slope-1 guide."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for label, g in scal.groupby("label", sort=False):
        axes[0].loglog(g["n_particles"], g["ms_per_step"], "o-", lw=1, ms=4,
                       label=f"{label} (N^{g['exponent'].iloc[0]:.2f})")
        axes[1].semilogx(g["n_particles"], g["ns_per_particle_step"], "o-", lw=1, ms=4, label=label)
    n = np.array([scal["n_particles"].min(), scal["n_particles"].max()], float)
    first = scal.iloc[scal["n_particles"].argmin()]
    axes[0].loglog(n, first["ms_per_step"] * n / n[0], "k:", lw=0.8, label="linear in N")
    axes[0].set(xlabel="particles N", ylabel="wall time per step [ms]", title="cost per step")
    axes[1].set(xlabel="particles N", ylabel="ns per particle-step", ylim=(0, None),
                title="cost per particle (flat = linear scaling)")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    for ext in ("png", "pdf"):
        fig.savefig(out / f"fig4_scaling.{ext}", dpi=150)
    plt.close(fig)
    return ["fig4_scaling"]


def _markdown(df: pd.DataFrame, percent: tuple[str, ...] = (), digits: int = 3) -> str:
    if df.empty:
        return "(nothing to show: no completed runs with a no_shifting reference at the same dx)\n"
    cols = list(df.columns)
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for _, r in df.iterrows():
        cells = []
        for c in cols:
            v = r[c]
            if isinstance(v, float):
                cells.append("–" if np.isnan(v) else
                             (f"{100 * v:+.2f} %" if c in percent else f"{v:.{digits}g}"))
            else:
                cells.append(str(v))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _accuracy_markdown(acc: pd.DataFrame) -> str:
    if acc.empty:
        return "(no runs)\n"

    def p(v, signed=False):
        return "–" if pd.isna(v) else (f"{100 * v:+.2f} %" if signed else f"{100 * v:.2f} %")

    lines = ["| dx | method | status | err a | err b | energy err | area err | volume err | "
             "dissipation vs delta_plus | flagged mean / max | rel. CPU |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for (dx, label), g in acc.groupby(["dx", "label"], sort=False):
        r = g.iloc[0]
        lines.append(
            f"| {dx:g} | `{label}` | {'/'.join(sorted(set(g['status'])))} | "
            f"{p(r['axis_error_a_15.687'])} ({p(r['axis_error_a_extent_15.687'])}) | "
            f"{p(r['axis_error_b_15.687'])} ({p(r['axis_error_b_extent_15.687'])}) | "
            f"{p(r['energy_error_20'], True)} | {p(r['area_error_20'], True)} | "
            f"{p(r['volume_error_20'], True)} | "
            f"{p(r['dissipation_improvement_vs_delta_plus'], True)} | "
            f"{p(r['flagged_mean'])} / {p(r['flagged_max'])} | {g['relative_cpu'].median():.2f} |")
    lines.append("| 0.01 | paper: L-NIIPS | | 2.2 % | 2.4 % | | | | +43 % | < 7 % | 1.36 |")
    return "\n".join(lines) + "\n"


def _figures(ts: pd.DataFrame, labels: dict, out: Path) -> list[str]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []

    def save(fig, name):
        fig.tight_layout()
        for ext in ("png", "pdf"):
            fig.savefig(out / f"{name}.{ext}", dpi=150)
        plt.close(fig)
        written.append(name)

    # one curve per method and dx: repetitions give the same physics
    runs, seen = [], set()
    for rid, g in ts.groupby("run_id", sort=False):
        key = (labels[rid], g["dx"].iloc[0])
        if key not in seen:
            seen.add(key)
            runs.append((rid, g.sort_values("t")))
    exact = max(runs, key=lambda r: r[1]["t"].max())[1] if runs else None

    fig, ax = plt.subplots(figsize=(8, 4.5))
    if exact is not None:
        ax.plot(exact["t"], exact["a_exact"], "k-", lw=2.5, alpha=0.35, label="exact a")
        ax.plot(exact["t"], exact["b_exact"], "k--", lw=2.5, alpha=0.35, label="exact b")
    for rid, g in runs:
        line, = ax.plot(g["t"], g["a_sph"], lw=1, label=f"{labels[rid]} a")
        ax.plot(g["t"], g["b_sph"], lw=1, ls="--", color=line.get_color())
    ax.axvline(T_PAPER, color="grey", lw=0.6, ls=":")
    ax.set(xlabel="t [s]", ylabel="semi-axis [m]", title="Semi-axes (second moments) vs exact")
    ax.legend(fontsize=7, ncol=2)
    save(fig, "fig1_semi_axes")

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for ax, col, title in zip(axes, ("kinetic_energy", "potential_energy"), ("kinetic", "potential")):
        if exact is not None:
            ax.plot(exact["t"], exact[f"{col}_exact"], "k-", lw=2.5, alpha=0.35, label="exact")
        for rid, g in runs:
            ax.plot(g["t"], g[col], lw=1, label=labels[rid])
        ax.set(xlabel="t [s]", title=f"{title} energy [J/m]")
    axes[0].legend(fontsize=7)
    save(fig, "fig2_energies")

    fig, ax = plt.subplots(figsize=(8, 4.5))
    for rid, g in runs:
        ax.plot(g["t"], 100 * g["mechanical_energy_error"], lw=1, label=labels[rid])
    ax.axhline(0, color="k", lw=0.6)
    ax.set(xlabel="t [s]", ylabel="mechanical energy error [%]",
           title="(E_k + E_p + E_c)(t) / (E_k + E_p)(0) - 1 (exact: 0)")
    ax.legend(fontsize=7)
    save(fig, "fig5_energy_error")

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for rid, g in runs:
        axes[0].plot(g["t"], 100 * g["flagged_fraction_mean"], lw=1, label=labels[rid])
        axes[1].plot(g["t"], 100 * g["area_error"], lw=1, label=labels[rid])
    axes[0].axhline(7, color="grey", ls=":", lw=0.8)
    axes[0].set(xlabel="t [s]", ylabel="particles moved per step [%]",
                title="shifted-particle share (paper, L-NIIPS: < 7 %)")
    axes[1].axhline(0, color="k", lw=0.6)
    axes[1].set(xlabel="t [s]", ylabel="area error [%]", title="a b / (a b)_exact - 1")
    axes[0].legend(fontsize=7)
    save(fig, "fig6_flagged_fraction")
    return written


def _particle_figures(results_dir: Path, sm: pd.DataFrame, labels: dict, out: Path) -> list[str]:
    """Paper Figs. 3-4: particles at t = 15.687 s, free surface red, its neighbours grey,
    with two zoom insets (tip of the major axis, flank of the minor axis); one panel per
    method at the finest dx that has a snapshot."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = []
    for label, g in sm.assign(label=[labels[r] for r in sm["run_id"]]).groupby("label", sort=False):
        for _, row in g.sort_values("dx").iterrows():
            snap = results.load_snapshot(results_dir, row["run_id"], T_PAPER)
            if snap is not None:
                panels.append((label, row, snap))
                break
    if not panels:
        return []
    fig, axes = plt.subplots(len(panels), 3, figsize=(13, 3.9 * len(panels)), squeeze=False,
                             gridspec_kw={"width_ratios": [2.2, 1, 1]})
    for (ax, z1, z2), (label, row, snap) in zip(axes, panels):
        x, y = snap["x"], snap["y"]
        fs, near = snap["free_surface"], snap["near_surface"]
        inner = ~fs & ~near

        def draw(a, size):
            a.scatter(x[inner], y[inner], s=size, c="tab:blue", lw=0)
            a.scatter(x[near], y[near], s=size, c="0.55", lw=0)
            a.scatter(x[fs], y[fs], s=size, c="tab:red", lw=0)
            a.set_aspect("equal")

        draw(ax, max(0.2, 3000.0 / x.size))
        ax.set_title(f"{label}, dx = {row['dx']:g} m, t = {T_PAPER} s", fontsize=9)
        w = 6 * row["dx"]
        centres = ((float(x.max()) - 0.8 * w, 0.0), (0.0, float(y.max()) - 0.8 * w))
        for k, (zoom, (cx, cy)) in enumerate(zip((z1, z2), centres)):
            draw(zoom, 18.0)
            zoom.set_xlim(cx - w, cx + w)
            zoom.set_ylim(cy - w, cy + w)
            zoom.set_title(f"zoom {k + 1}", fontsize=9)
            ax.add_patch(plt.Rectangle((cx - w, cy - w), 2 * w, 2 * w, fill=False, lw=0.8))
            ax.annotate(str(k + 1), (cx + w, cy + w), fontsize=8)
    fig.suptitle("Particles at tU/R = 15.687: free surface (red), within 2h of it (grey), "
                 "interior (blue)", fontsize=10)
    fig.tight_layout()
    for ext in ("png", "pdf"):
        fig.savefig(out / f"fig3_particles.{ext}", dpi=170)
    plt.close(fig)
    return ["fig3_particles"]


def build(results_dir: Path, out: Path | None = None, registry=None, command: str = "") -> Path:
    """Write table2.*, accuracy.*, figures and index.md from the tables in results_dir."""
    from shiftbench.runner import versions
    results_dir = Path(results_dir)
    out = Path(out) if out is not None else results_dir / "report"
    out.mkdir(parents=True, exist_ok=True)
    ts, sm, meta = results.load(results_dir)
    labels = run_labels(sm, registry)
    acc = accuracy_table(ts, sm, labels)
    t2 = table2(sm, labels)
    acc.to_csv(out / "accuracy.csv", index=False)
    t2.to_csv(out / "table2.csv", index=False)
    (out / "accuracy.md").write_text(
        "# Accuracy (oscillating droplet)\n\nOne row per method and dx (repetitions give the same "
        "numbers; CPU is their median). Axis errors |a - a_exact| / a_exact at tU/R = 15.687 s "
        "from second moments (extent + dx/2 in brackets); energy, area and volume errors signed, "
        "at 20 s; dissipation improvement = 1 - |energy error| / |energy error of delta_plus|. "
        "Paper (L-NIIPS, dx = 0.01): axis errors 2.2 % / 2.4 %, 43 % less dissipation than "
        "Explicit, < 7 % of particles in the linear system.\n\n" + _accuracy_markdown(acc))
    phases = phase_table(sm, labels)
    phases.to_csv(out / "phases.csv", index=False)
    (out / "table2.md").write_text(
        "# Table II: relative CPU time\n\nMedian over repetitions of cpu_s / cpu_s(no_shifting) "
        "at the same dx (min–max in the spread columns); numba compilation excluded and shown "
        "apart. Paper: No-Shifting 1.0, L-NIIPS 1.36, Explicit 1.10.\n\n" + _markdown(t2)
        + "\n## Where the time goes (ms per step, median over repetitions)\n\n"
        + _markdown(phases))
    labels_by_run = dict(zip(sm["run_id"], labels))
    if sm["dx"].nunique() > 1:
        labels_by_run = {rid: f"{lab} dx={dx:g}" for rid, lab, dx in zip(sm["run_id"], labels, sm["dx"])}
    figs = _figures(ts, labels_by_run, out) + _particle_figures(results_dir, sm, labels_by_run, out)
    tables = "* [Table II](table2.md)\n* [Accuracy](accuracy.md)\n"
    if sm["n_particles"].nunique() >= 3:
        scal = scaling_table(sm, labels)
        scal.to_csv(out / "scaling.csv", index=False)
        (out / "scaling.md").write_text(
            "# Cost per step against particle count\n\nWall time per step (solver + shifting, "
            "compilation excluded), median over repetitions; exponent = slope of a log-log fit "
            "of ms/step against N.\n\n" + _markdown(scal))
        figs += _scaling_figure(scal, out)
        tables += "* [Scaling](scaling.md)\n"
    (out / "index.md").write_text(
        "# shiftbench report\n\n"
        f"* results: `{results_dir}`\n* command: `{command}`\n"
        f"* machine: {platform.machine()}, {platform.processor() or 'cpu'}, "
        f"threads {sorted(set(sm['threads']))}\n"
        f"* versions: {', '.join(f'{k} {v}' for k, v in versions().items())}\n\n"
        "## Tables\n\n" + tables + "\n## Figures\n\n"
        + "".join(f"![{f}]({f}.png)\n\n" for f in figs))
    return out
