"""The droplet's own report figures: the NIIPS paper's Figs. 3-4 (particles near the surface)
and Fig. 6 (the share of particles in the linear system)."""
from __future__ import annotations



def zoom_figures(report, t: float) -> list[str]:
    """Per dx: the particles at time t [s] near the tip of the x axis and the top of the y
    axis, two rows (tip, flank) per three methods; each window square, the same for every
    method, and wide enough (at least 12 dx) to hold the exact ellipse's tip and every
    method's outermost particle there with 3 dx to spare. Free surface red, within 2h of it
    grey, interior blue; the exact ellipse drawn. Returns the names saved."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.lines import Line2D

    names = []
    for dx, g in report.sm.groupby("dx", sort=True):
        rows = []
        for label, runs in g.groupby("label", sort=False):
            snap = report.snapshot(runs["run_id"].iloc[0], t)
            if snap is not None:
                rows.append((label, runs["run_id"].iloc[0], snap))
        if not rows:
            continue
        case = report.instance(rows[0][1])
        outline = case.exact_outline(t) if case is not None else None
        _, a_ex, b_ex = case.exact(t) if case is not None else (0.0, np.nan, np.nan)
        # the outermost particle on each axis, per method (within 2 dx of the axis)
        def outermost(along, across):
            near_axis = along[np.abs(across) < 2 * dx]
            return float(near_axis.max()) if near_axis.size else np.nan
        tips = [outermost(s["x"], s["y"]) for _, _, s in rows]
        tops = [outermost(s["y"], s["x"]) for _, _, s in rows]
        windows = []
        for ends in (tips + [a_ex], tops + [b_ex]):
            lo, hi = np.nanmin(ends) - 3 * dx, np.nanmax(ends) + 3 * dx
            windows.append(((lo + hi) / 2, max(6 * dx, (hi - lo) / 2)))
        per_row = min(3, len(rows))
        blocks = -(-len(rows) // per_row)
        fig, axes = plt.subplots(2 * blocks, per_row, figsize=(2.8 * per_row + 0.4,
                                                               2.9 * 2 * blocks + 0.6),
                                 squeeze=False, layout="constrained")
        for k, (label, run_id, snap) in enumerate(rows):
            x, y = snap["x"], snap["y"]
            fs, near = snap["free_surface"], snap["near_surface"]
            b, col = divmod(k, per_row)
            for r, ((c, w), where) in enumerate(zip(windows, ("tip of the x axis",
                                                              "top of the y axis"))):
                ax = axes[2 * b + r, col]
                for mask, color in ((~fs & ~near, "tab:blue"), (near, "0.55"), (fs, "tab:red")):
                    ax.scatter(x[mask], y[mask], s=14, c=color, lw=0)
                if outline is not None:
                    ax.plot(outline[0], outline[1], "k-", lw=0.8)
                cx, cy = (c, 0.0) if r == 0 else (0.0, c)
                ax.set(xlim=(cx - w, cx + w), ylim=(cy - w, cy + w), aspect="equal")
                ax.set_title(f"{label}: {where}", fontsize=8)
                ax.tick_params(labelsize=7)
        for k in range(len(rows), blocks * per_row):  # empty places of the last block
            b, col = divmod(k, per_row)
            axes[2 * b, col].set_visible(False)
            axes[2 * b + 1, col].set_visible(False)
        handles = [Line2D([], [], ls="", marker="o", color=c, label=lab) for c, lab in
                   (("tab:red", "free surface"), ("0.55", "within 2h of it"),
                    ("tab:blue", "interior"))] + [Line2D([], [], color="k", lw=0.8,
                                                         label="exact ellipse")]
        fig.legend(handles=handles, loc="outside lower center", ncol=4, fontsize=8, frameon=False)
        fig.suptitle(f"Droplet surface at tU/R = {t:g}, dx = {dx:g} m (NIIPS paper Figs. 3-4); "
                     "x, y [m]", fontsize=10)
        names.append(report.save(fig, f"droplet_surface_zoom_t{t:g}_dx{dx:g}"))
    return names


def system_share_figures(report, paper_share: float) -> list[str]:
    """The NIIPS paper's Fig. 6: per dx, the share of particles in the linear system over the
    run (mean over the steps of each sample interval, and the largest step's), the share of
    Algorithm 1's triggers (h|grad C| above the threshold), and the paper's bound. Only for
    methods that report them (shift_system_fraction_*); returns the names saved."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ts = report.ts
    if "shift_system_fraction_mean" not in ts:
        return []
    names = []
    colors = report.colors()  # each method's colour in every figure of the report
    for dx, g in ts[ts["shift_system_fraction_mean"].notna()].groupby("dx", sort=True):
        fig, ax = plt.subplots(figsize=(7.4, 5.0), layout="constrained")
        for label, runs in g.groupby("label", sort=False):
            run = runs[runs["repeat"] == runs["repeat"].min()].sort_values("t").iloc[1:]
            color = colors[label]
            ax.plot(run["t"], 100 * run["shift_system_fraction_mean"], color=color, lw=1.2,
                    label=f"{label}: in the system (step mean)")
            ax.plot(run["t"], 100 * run["shift_system_fraction_max"], color=color, lw=0.5,
                    alpha=0.6, label=f"{label}: largest step")
            if "shift_over_threshold_fraction_mean" in run:
                ax.plot(run["t"], 100 * run["shift_over_threshold_fraction_mean"], color=color,
                        lw=1.0, ls="--", label=f"{label}: over the threshold")
        ax.axhline(100 * paper_share, color="k", lw=0.8, ls=":",
                   label=f"paper: < {100 * paper_share:g} % (Fig. 6)")
        ax.set(xlabel="t [s]", ylabel="share of the particles [%]", ylim=(0, None),
               title=f"Particles in the linear system per step, dx = {dx:g} m "
                     "(NIIPS paper Fig. 6)")
        ax.title.set_fontsize(10)
        fig.legend(loc="outside lower center", fontsize=7, ncol=2, frameon=False)
        names.append(report.save(fig, f"droplet_system_share_dx{dx:g}"))
    return names
