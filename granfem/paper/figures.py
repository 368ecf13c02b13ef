"""The paper's figures from our runs (matplotlib, Agg backend; imported only by the paper
command). One panel per packing where curves would crowd, a distinct colour per series,
legends outside the axes, the paper's quantities on the axes (K/kn, G/kn, kt/kn)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from granfem.paper import analysis  # noqa: E402
from granfem.paper.collect import EQ21, EXACT, Run, subassembly  # noqa: E402

DPI = 130
EXACT_STYLE = {"color": "black", "lw": 1.8, "label": "exact (global solve)", "zorder": 5}
EQ21_STYLE = {"color": "0.45", "ls": "--", "lw": 1.3, "label": "uniform strain, Eq. 21"}
ORDER_COLOURS = {1: "#1b9e77", 2: "#d95f02", 3: "#7570b3", 4: "#e7298a", 5: "#66a61e",
                 6: "#e6ab02", 7: "#a6761d", 8: "#1f78b4"}
PACKING_COLOURS = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b",
                   "#17becf", "#bcbd22"]


def colour(i: int) -> str:
    return PACKING_COLOURS[i % len(PACKING_COLOURS)]


def title(packing: str, coordination: float | None) -> str:
    return f"{packing}  (Γ = {coordination:.2f})" if coordination is not None else packing


def _save(fig, out: Path, name: str, legend_handles=None, legend_cols: int = 4) -> Path:
    if legend_handles:
        handles, labels = legend_handles
        fig.legend(handles, labels, loc="lower center", ncol=legend_cols, frameon=False,
                   bbox_to_anchor=(0.5, 0.0), fontsize=8)
        fig.tight_layout(rect=(0, 0.06 + 0.035 * ((len(labels) - 1) // legend_cols), 1, 1))
    else:
        fig.tight_layout()
    path = Path(out) / name
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


MIN_WIDTH = 7.0  # inches: room for the legend below a single panel
MARKERS = "osD^v<>p"
ORDER_LABEL = "sub-assembly order m (0: uniform strain)"


def _panels(n: int, rows: int = 1, width: float = 3.6, height: float = 3.2):
    fig, axes = plt.subplots(rows, n, figsize=(max(width * n, MIN_WIDTH), height * rows + 0.6),
                             squeeze=False)
    return fig, axes


def _log_ticks(ax):
    """Plain numbers on a log y axis; minor ticks labelled where it spans less than a decade."""
    from matplotlib import ticker

    low, high = ax.get_ylim()
    if high / low < 100:
        ax.yaxis.set_major_locator(ticker.LogLocator(subs=(1.0, 2.0, 5.0)))
    ax.yaxis.set_major_formatter(ticker.FormatStrFormatter("%g"))
    if high / low < 3:
        ax.yaxis.set_minor_formatter(ticker.FormatStrFormatter("%.2g"))
        ax.tick_params(axis="y", which="minor", labelsize=7)
    else:
        ax.yaxis.set_minor_formatter(ticker.NullFormatter())


def fig3(distributions: dict, stats: dict, out: Path) -> Path:
    """E(theta), 1 degree bins, against the isotropic 1/(2 pi), one polar panel per packing."""
    names = list(distributions)
    fig = plt.figure(figsize=(3.4 * len(names), 3.9))
    for i, name in enumerate(names):
        theta, e = distributions[name]
        ax = fig.add_subplot(1, len(names), i + 1, projection="polar")
        ax.plot(np.append(theta, theta[0]), np.append(e, e[0]), color="tab:blue", lw=0.7,
                label="E(θ), 1° bins")
        ax.plot(np.linspace(0, 2 * np.pi, 361), np.full(361, 1 / (2 * np.pi)), color="tab:red",
                lw=1.2, label="isotropic, 1/(2π)")
        ax.set_rmax(0.25)
        ax.set_rticks([0.1, 0.2])
        ax.tick_params(labelsize=7)
        s = stats[name]
        ax.set_title(f"{title(name, s['coordination'])}\nfabric anisotropy "
                     f"{s['fabric_anisotropy']:.3f}", fontsize=9)
    return _save(fig, out, "fig3_contact_distribution.png",
                 fig.axes[0].get_legend_handles_labels(), 2)


def fig5(sizes: dict, fits: dict, coordinations: dict, out: Path) -> Path:
    """N_avg(m) against m per packing, with the quadratic fit."""
    fig, ax = plt.subplots(figsize=(5.6, 4.0))
    mm = np.linspace(1, 8, 100)
    for i, (name, n_avg) in enumerate(sizes.items()):
        m = np.array(sorted(n_avg))
        ax.plot(m, [n_avg[k] for k in m], MARKERS[i % len(MARKERS)], color=colour(i), mfc="none",
                label=f"{title(name, coordinations.get(name))}")
        a, b, c = fits[name]
        ax.plot(mm, np.polyval(fits[name], mm), "-", color=colour(i), lw=0.9,
                label=f"fit {a:.2f} m² {b:+.2f} m {c:+.2f}")
    ax.set_xlabel("sub-assembly order m")
    ax.set_ylabel("N_avg(m)")
    ax.set_title("inner particles per sub-assembly (Fig. 5)", fontsize=9)
    ax.grid(alpha=0.3)
    return _save(fig, out, "fig5_subassembly_size.png", ax.get_legend_handles_labels(), 2)


def fig6(runs: list[Run], coordinations: dict, out: Path, kt: float = 0.5) -> Path:
    """Energy- and stress-based G against m (m = 0: the uniform strain), exact value."""
    fig, axes = _panels(len(runs))
    for ax, run in zip(axes[0], runs):
        exact = run.value("G", kt, **EXACT)
        for predictor, style in (("stress", dict(color="tab:blue", marker="o")),
                                 ("energy", dict(color="tab:orange", marker="s"))):
            m, g = analysis.orders_curve(run, "G", predictor, kt=kt)
            ax.plot(m, g, lw=1.2, label=f"{predictor}-based", **style)
        ax.axhline(exact, **EXACT_STYLE)
        eq21 = run.value("G", kt, **EQ21)
        ax.plot([0], [eq21], "x", color="0.3", ms=8, label="uniform strain, Eq. 21 (m = 0)")
        ax.set_xlabel(ORDER_LABEL)
        ax.set_ylabel("G/kn")
        ax.set_title(f"{title(run.packing, coordinations.get(run.packing))}, kt/kn = {kt:g}",
                     fontsize=9)
        ax.grid(alpha=0.3)
    return _save(fig, out, "fig6_energy_stress.png", axes[0][0].get_legend_handles_labels(), 4)


def fig7(runs: list[Run], coordinations: dict, out: Path, orders=(1, 2, 3, 4)) -> Path:
    """K (top) and G (bottom) against kt/kn: exact, Eq. 21, m = 1-4 (stress-based)."""
    fig, axes = _panels(len(runs), rows=2, height=3.0)
    for col, run in enumerate(runs):
        for row, quantity in enumerate(("K", "G")):
            ax = axes[row][col]
            kt, exact = run.curve(quantity, **EXACT)
            ax.plot(kt, exact, **EXACT_STYLE)
            ax.plot(*run.curve(quantity, **EQ21), **EQ21_STYLE)
            for m in orders:
                ax.plot(*run.curve(quantity, **subassembly(m)), "-o", ms=3, lw=1.0,
                        color=ORDER_COLOURS[m], label=f"m = {m} (stress-based)")
            ax.set_xlabel("kt/kn")
            ax.set_ylabel(f"{quantity}/kn")
            ax.set_xlim(0, 1.02)
            ax.grid(alpha=0.3)
            if row == 0:
                ax.set_title(title(run.packing, coordinations.get(run.packing)), fontsize=9)
    return _save(fig, out, "fig7_moduli.png", axes[0][0].get_legend_handles_labels(), 6)


def fig8(runs: list[Run], coordinations: dict, out: Path, kt: float = 0.5) -> Path:
    """G against m with the local and the average contact stiffness (Eqs. 16, 24)."""
    runs = [r for r in runs if r.orders(stiffness="average")]
    fig, axes = _panels(max(len(runs), 1))
    styles = {("local", "stress"): dict(color="tab:blue", marker="o", ls="-"),
              ("average", "stress"): dict(color="tab:red", marker="^", ls="-"),
              ("local", "energy"): dict(color="tab:blue", marker="o", ls=":", mfc="none"),
              ("average", "energy"): dict(color="tab:red", marker="^", ls=":", mfc="none")}
    for ax, run in zip(axes[0], runs):
        for (stiffness, predictor), style in styles.items():
            m, g = analysis.orders_curve(run, "G", predictor, stiffness=stiffness, kt=kt)
            ax.plot(m, g, lw=1.2, label=f"{stiffness} stiffness, {predictor}-based", **style)
        ax.axhline(run.value("G", kt, **EXACT), **EXACT_STYLE)
        ax.set_xlabel(ORDER_LABEL)
        ax.set_ylabel("G/kn")
        ax.set_title(f"{title(run.packing, coordinations.get(run.packing))}, kt/kn = {kt:g}",
                     fontsize=9)
        ax.grid(alpha=0.3)
    return _save(fig, out, "fig8_average_stiffness.png", axes[0][0].get_legend_handles_labels(),
                 3)


def fig9(runs: list[Run], coordinations: dict, out: Path, bounds: dict | None = None) -> Path:
    """Log-log K and G against kt/kn (exact, Eq. 21), the kt = 0 value as a level, and the
    lower bound on K from the packing's contact forces (granfem.paper.bounds)."""
    fig, axes = _panels(len(runs), rows=2, height=3.0)
    for col, run in enumerate(runs):
        for row, quantity in enumerate(("K", "G")):
            ax = axes[row][col]
            kt, exact = run.curve(quantity, **EXACT)
            pos = (kt > 0) & (exact > 0)
            ax.loglog(kt[pos], exact[pos], "-o", ms=3, **EXACT_STYLE)
            kt21, eq21 = run.curve(quantity, **EQ21)
            ax.loglog(kt21[kt21 > 0], eq21[kt21 > 0], **EQ21_STYLE)
            zero = run.value(quantity, 0.0, **EXACT)
            bound = (bounds or {}).get(run.packing)
            if quantity == "K" and bound is not None and bound["balanced"]:
                from granfem.paper.bounds import bulk_lower_bound
                from granfem.paper.packings import network

                kk = np.logspace(np.log10(kt[pos].min()), 0, 60)
                low = bulk_lower_bound(network(str(run.scene.packing_file)), kk)
                ax.loglog(kk[low > 0], low[low > 0], color="tab:green", ls=":", lw=1.4,
                          label="lower bound from the contact forces")
            if zero:
                ax.axhline(zero, color="tab:purple", ls="-.", lw=1.0, label="exact at kt = 0")
            ax.set_xlabel("kt/kn")
            ax.set_ylabel(f"{quantity}/kn")
            ax.grid(alpha=0.3, which="both")
            _log_ticks(ax)
            if row == 0:
                ax.set_title(f"{title(run.packing, coordinations.get(run.packing))}\n"
                             f"{_fig9_note(run)}", fontsize=8.5)
    handles = {}
    for ax in axes.ravel():
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    return _save(fig, out, "fig9_small_kt.png", (list(handles.values()), list(handles)), 3)


def _fig9_note(run: Run) -> str:
    """The slope of K at small kt and K(1)/K(kt -> 0), for a panel's title."""
    slope = analysis.small_kt_slope(run, "K")
    ratio = analysis.stiffness_ratios(run, "K")
    text = [f"K slope {slope:.3f} (1e-6 to 1e-3)"] if slope is not None else []
    if ratio.get("ratio_to_0"):
        text.append(f"K(1)/K(0) = {ratio['ratio_to_0']:.3g}")
    elif ratio.get("ratio_to_smallest_kt"):
        text.append(f"K(1)/K({ratio['smallest_kt']:g}) = {ratio['ratio_to_smallest_kt']:.3g}")
    return ", ".join(text)


def fig10(runs: list[Run], coordinations: dict, out: Path) -> Path:
    """G/K of the exact moduli against kt/kn, one curve per packing."""
    fig, ax = plt.subplots(figsize=(5.6, 4.0))
    for i, run in enumerate(runs):
        ratio = analysis.shear_over_bulk(run)
        kt, gk = np.array(ratio["kt"]), np.array(ratio["G_over_K"], dtype=float)
        pos = (kt > 0) & np.isfinite(gk)
        ax.semilogx(kt[pos], gk[pos], "-o", ms=3, color=colour(i),
                    label=title(run.packing, coordinations.get(run.packing)))
    ax.set_xlabel("kt/kn")
    ax.set_ylabel("G/K (exact)")
    ax.grid(alpha=0.3, which="both")
    return _save(fig, out, "fig10_G_over_K.png", ax.get_legend_handles_labels(), 2)

