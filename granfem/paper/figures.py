"""The paper's figures from our runs (matplotlib, Agg backend; imported only by the paper
command). One panel per packing where curves would crowd, a distinct colour per series,
legends below the axes, the paper's quantities on the axes (K/kn, G/kn, kt/kn) and each
packing named by its Γ and history (``title``), not by its file.

The exact value (the global solve, the paper's "DEM") is blue, as the paper's Fig. 6 caption
calls it, in every figure. Margins are fixed in inches (``_layout``) rather than fitted by
matplotlib's tight layout, which measured every tick label of every panel once more before
the figure was drawn (about 40 % of the drawing time), titles sit at a fixed height and log
axes carry no minor ticks unless they span a single decade."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
# titles at a fixed height: matplotlib otherwise measures every panel's axis labels once more
# to place each title (a quarter of the drawing time)
matplotlib.rcParams["axes.titley"] = 1.0
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib import ticker  # noqa: E402
from matplotlib.legend_handler import HandlerTuple  # noqa: E402

from granfem.paper import analysis, reference  # noqa: E402
from granfem.paper.collect import EQ21, EXACT, Run, subassembly  # noqa: E402

DPI = 130
EXACT_COLOUR = "tab:blue"
EXACT_STYLE = {"color": EXACT_COLOUR, "lw": 1.8, "label": "exact (global solve; the paper's DEM)",
               "zorder": 5}
EQ21_STYLE = {"color": "0.45", "ls": "--", "lw": 1.3, "label": "uniform strain, Eq. 21"}
ORDER_COLOURS = {1: "#1b9e77", 2: "#d95f02", 3: "#7570b3", 4: "#e7298a", 5: "#66a61e",
                 6: "#e6ab02", 7: "#a6761d", 8: "#666666"}
PACKING_COLOURS = ["#d62728", "#1f77b4", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b",
                   "#17becf", "#bcbd22"]
MARKERS = "osD^v<>p"
ORDER_LABEL = "sub-assembly order m (0: uniform strain)"
BELOW_LABEL = "hollow: below the exact value"
# inches: room for axis labels and titles around the panels, and for each legend row
LEFT, RIGHT, TOP, BOTTOM, LEGEND_ROW = 0.75, 0.2, 0.55, 0.55, 0.2
MIN_WIDTH = 7.0  # inches: room for the legend below a single panel
BIN_COUNT = 100  # Fig. 3: at least this many contact directions expected per bin (+-10 %)


def colour(i: int) -> str:
    return PACKING_COLOURS[i % len(PACKING_COLOURS)]


def describe(info: dict | None) -> str:
    """A packing as the paper describes its assemblies: its history and size."""
    if not info:
        return ""
    mu = info.get("mu")
    history = ("frictionless compression" if not mu else
               f"frictional compression (μ = {mu:g})")
    return f"{history}, {info['N']:,} disks" if info.get("N") else history


def title(packing: str, info: dict | None, lines: int = 1) -> str:
    """'Γ = 3.54, frictional compression (μ = 0.5), 2,000 disks' from the packing's statistics
    (granfem.paper.packings.statistics); the file's label only if there are none."""
    if not info or info.get("coordination") is None:
        return packing
    sep = "\n" if lines > 1 else ", "
    return f"Γ = {info['coordination']:.2f}{sep}{describe(info)}"


def _layout(fig, legend_rows: int = 0, title_lines: int = 1, wspace: float = 0.3,
            hspace: float = 0.45, left: float = LEFT):
    """Fixed margins in inches (no tight layout: see the module docstring)."""
    w, h = fig.get_size_inches()
    bottom = BOTTOM + LEGEND_ROW * legend_rows + (0.1 if legend_rows else 0.0)
    top = TOP + 0.15 * (title_lines - 1)
    fig.subplots_adjust(left=left / w, right=1 - RIGHT / w, bottom=bottom / h, top=1 - top / h,
                        wspace=wspace, hspace=hspace)


def _panels(n: int, rows: int = 1, width: float = 3.6, height: float = 3.2, legend_rows=1,
            title_lines: int = 1, sharex: bool = False, left: float = LEFT):
    """A figure of ``rows`` x ``n`` panels, sized so that each panel keeps its size."""
    extra = BOTTOM + LEGEND_ROW * legend_rows + TOP + 0.15 * (title_lines - 1)
    fig, axes = plt.subplots(rows, n, figsize=(max(width * n, MIN_WIDTH), height * rows + extra),
                             squeeze=False, sharex=sharex)
    _layout(fig, legend_rows, title_lines, left=left)
    return fig, axes


def _legend_rows(n_labels: int, cols: int) -> int:
    return (n_labels + cols - 1) // cols


def _save(fig, out: Path, name: str, legend_handles=None, legend_cols: int = 4) -> Path:
    if legend_handles:
        handles, labels = legend_handles
        fig.legend(handles, labels, loc="lower center", ncol=legend_cols, frameon=False,
                   bbox_to_anchor=(0.5, 0.0), fontsize=8,
                   handler_map={tuple: HandlerTuple(ndivide=None)})
    path = Path(out) / name
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def _unique_handles(axes) -> tuple[list, list]:
    handles = {}
    for ax in np.ravel(axes):
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    return list(handles.values()), list(handles)


def _sci(value: float) -> str:
    """10^k and a x 10^k in one typography (mathtext), for every log axis."""
    if value <= 0:
        return ""
    exponent = int(np.floor(np.log10(value) + 1e-9))
    mantissa = value / 10.0**exponent
    if abs(mantissa - 1) < 1e-6:
        return f"$10^{{{exponent}}}$"
    return f"${mantissa:.0f}\\times10^{{{exponent}}}$"


def _log_axis(ax, axis: str = "y"):
    """Whole decades on a log axis, at least one, so that every panel reads the same way:
    decades labelled 10^k; where the axis spans a single decade, 2 and 5 x 10^k too."""
    get = ax.get_ylim if axis == "y" else ax.get_xlim
    low, high = get()
    lo, hi = np.floor(np.log10(low) + 1e-9), np.ceil(np.log10(high) - 1e-9)
    hi = max(hi, lo + 1)
    (ax.set_ylim if axis == "y" else ax.set_xlim)(10.0**lo, 10.0**hi)
    which = ax.yaxis if axis == "y" else ax.xaxis
    step = max(1, int(np.ceil((hi - lo) / 6)))  # at most about six labelled decades
    which.set_major_locator(ticker.LogLocator(base=10.0**step, numticks=12))
    which.set_major_formatter(ticker.FuncFormatter(lambda v, _: _sci(v)))
    if hi - lo <= 1:
        which.set_minor_locator(ticker.LogLocator(subs=(2.0, 5.0), numticks=12))
        which.set_minor_formatter(ticker.FuncFormatter(lambda v, _: _sci(v)))
        ax.tick_params(axis=axis, which="minor", labelsize=7.5)
    else:  # no minor ticks: each costs a tick object and a text extent when drawn
        which.set_minor_locator(ticker.NullLocator())


def bin_width(contacts: int, target: int = BIN_COUNT) -> int:
    """Fig. 3's bin width in whole degrees (a divisor of 360, the paper's 1 at least) so that
    each bin expects at least ``target`` of the 2 x ``contacts`` directions (each contact is
    counted at theta and theta + pi): counting noise about 1/sqrt(target)."""
    for width in (w for w in range(1, 361) if 360 % w == 0):
        if 2 * contacts * width / 360 >= target:
            return width
    return 360


def rebin(theta: np.ndarray, e: np.ndarray, width: int) -> tuple[np.ndarray, np.ndarray]:
    """E(theta) of 1-degree bins merged ``width`` at a time (the mean: E is a density)."""
    k = len(theta) // (360 // width)
    return theta.reshape(-1, k).mean(axis=1), e.reshape(-1, k).mean(axis=1)


def contacts_of(info: dict) -> int:
    """The filtered network's contacts from Section 4's numbers: Γ N_active / 2."""
    return int(round(info["coordination"] * info["N"]
                     * (1 - info["rattlers_after_filtering"]) / 2))


def fig3(distributions: dict, stats: dict, out: Path) -> Path:
    """E(theta) against the isotropic 1/(2 pi), one polar panel per packing, in bins that
    hold about BIN_COUNT contact directions or more (1 degree, the paper's, at 50,000 disks),
    with the +-2 sigma band of the counting noise of that bin width."""
    names = list(distributions)
    fig = plt.figure(figsize=(3.4 * len(names), 4.3))
    fig.subplots_adjust(left=0.03, right=0.97, bottom=0.16, top=0.78, wspace=0.35)
    for i, name in enumerate(names):
        theta, e = distributions[name]
        s = stats[name]
        width = bin_width(contacts_of(s))
        theta, e = rebin(np.asarray(theta), np.asarray(e), width)
        per_bin = 2 * contacts_of(s) * width / 360
        ax = fig.add_subplot(1, len(names), i + 1, projection="polar")
        ax.plot(np.append(theta, theta[0]), np.append(e, e[0]), color="tab:blue", lw=0.8,
                label="E(θ) in the bins of the panel")
        ring = np.linspace(0, 2 * np.pi, 181)
        iso = 1 / (2 * np.pi)
        ax.plot(ring, np.full_like(ring, iso), color="tab:red", lw=1.2,
                label="isotropic, 1/(2π)")
        for sign in (-1, 1):
            ax.plot(ring, np.full_like(ring, iso * (1 + sign * 2 / np.sqrt(per_bin))),
                    color="tab:red", lw=0.6, ls=":",
                    label="±2σ counting noise of the bins" if sign > 0 else None)
        ax.set_rmax(0.25)
        ax.set_rticks([0.1, 0.2])
        ax.tick_params(labelsize=7)
        ax.set_title(f"{title(name, s, lines=2)}\n{width}° bins ({per_bin:.0f} per bin), "
                     f"fabric anisotropy {s['fabric_anisotropy']:.3f}", fontsize=8.5)
    return _save(fig, out, "fig3_contact_distribution.png",
                 fig.axes[0].get_legend_handles_labels(), 3)


def fig4(runs: list[Run], stats: dict, out: Path, kt: float = reference.FIG4_KT,
         order: int = reference.FIG4_ORDER) -> Path:
    """The paper's Fig. 4 from the pinv scenes (every contact kept, the network before
    Section 4's filtering): top, the distribution of the patches' condition numbers per
    order m; bottom, the worst patch of order ``order`` (the paper's m = 2) and the
    eigenvector of its smallest eigenvalue, displacements as arrows and rotations as dotted
    radii turned from the horizontal."""
    runs = [r for r in runs if analysis.conditioning(r, kt)]
    fig, axes = _panels(max(len(runs), 1), rows=2, width=5.0, height=3.8, legend_rows=2,
                        title_lines=3)
    for col, run in enumerate(runs):
        info = stats.get(run.packing)
        cond = analysis.conditioning(run, kt)
        ax = axes[0][col]
        for m, c in cond.items():
            edges = np.append(c["histogram"]["edges"], c["histogram"]["edges"][-1] + 1.0)
            counts = np.append(c["histogram"]["counts"], c["count_singular"]).astype(float)
            ax.stairs(np.where(counts > 0, counts, np.nan), edges, color=ORDER_COLOURS[m],
                      lw=1.3, label=f"m = {m}")
        top = edges[-1]
        ax.set_xlim(0, top)
        ticks = list(range(0, int(top) - 1, 4))
        ax.set_xticks(ticks + [top - 0.5], [str(t) for t in ticks] + ["sing."])
        ax.axvline(np.log10(reference.FIG4_CONDITION), color="k", ls=":", lw=1.0,
                   label="the paper's Fig. 4 patch (1300)")
        ax.set_yscale("log")
        ax.set_xlabel("log10 λmax/λmin of a patch (sing.: λmin ≤ 0)")
        ax.set_ylabel("patches")
        ax.grid(alpha=0.3)
        ax.set_title(f"{title(run.packing, info)}\nbefore filtering, kt/kn = {kt:g}: "
                     f"patches per order m", fontsize=8.5)
        ax = axes[1][col]
        patch = analysis.worst_patch(run, order, kt)
        if patch is None:
            ax.set_axis_off()
            continue
        _draw_patch(ax, patch)
        cond_text = (f"singular (λmax/λmin {patch['condition']:.2g})"
                     if patch["singular"] else f"λmax/λmin = {patch['condition']:.3g}")
        energy = ("" if patch["normal_energy_share"] is None else
                  f", {100 * patch['normal_energy_share']:.0f} % of its energy in normal springs")
        ax.set_title(f"worst patch, m = {order}: N = {patch['N']}, {cond_text}\n"
                     f"its {'null' if patch['singular'] else 'smallest'} mode: "
                     f"{100 * patch['rotation_share']:.0f} % rotation{energy}", fontsize=8.5)
    handles, labels = _unique_handles(axes)
    return _save(fig, out, "fig4_near_singular.png", (handles, labels), 4)


def _draw_patch(ax, patch: dict):
    from matplotlib.collections import LineCollection
    from matplotlib.patches import Circle

    pos, radius, centre = patch["position"], patch["radius"], patch["centre"]
    inner = set(int(n) for n in patch["inner"])
    for node in patch["nodes"]:
        node = int(node)
        if node not in pos:
            continue
        face = ("tab:red" if node == centre else "#f4cccc" if node in inner else "#1f3c88")
        ax.add_patch(Circle(pos[node], radius[node], facecolor=face, edgecolor="k", lw=0.4,
                            alpha=0.85, label=None))
    segments = [(pos[int(p)], pos[int(q)]) for p, q in patch["contacts"]
                if int(p) in pos and int(q) in pos]
    ax.add_collection(LineCollection(segments, colors="0.3", lw=0.6))
    inner_nodes = np.array(sorted(inner))
    order_in = {int(n): i for i, n in enumerate(np.sort(patch["inner"]))}
    xy = np.array([pos[n] for n in inner_nodes])
    shift = np.array([patch["displacement"][order_in[n]] for n in inner_nodes])
    turn = np.array([patch["rotation"][order_in[n]] for n in inner_nodes])
    rbar = float(np.mean(radius[inner_nodes]))
    scale = 1.5 * rbar / max(np.abs(shift).max(), 1e-300)
    ax.quiver(xy[:, 0], xy[:, 1], shift[:, 0] * scale, shift[:, 1] * scale, angles="xy",
              scale_units="xy", scale=1, color="k", width=0.006, zorder=6)
    if turn.size:  # the plane's one rotation per particle, as a turned radius
        angle = turn[:, 0] / max(np.abs(turn).max(), 1e-300) * (np.pi / 3)
        r = radius[inner_nodes]
        ax.add_collection(LineCollection(
            [((x, y), (x + ri * np.cos(t), y + ri * np.sin(t)))
             for (x, y), ri, t in zip(xy, r, angle)], colors="k", linestyles=":", lw=1.2,
            zorder=7))
    every = np.array([pos[int(n)] for n in patch["nodes"] if int(n) in pos])
    pad = 1.5 * float(radius.max())
    ax.set_xlim(every[:, 0].min() - pad, every[:, 0].max() + pad)
    ax.set_ylim(every[:, 1].min() - pad, every[:, 1].max() + pad)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    # legend entries for the colours (the paper's: centre red, outer dark blue)
    for face, label in (("tab:red", "centre particle"), ("#f4cccc", "inner particles"),
                        ("#1f3c88", "outer particles (mean field)")):
        ax.plot([], [], "o", color=face, mec="k", ms=7, label=label)
    ax.plot([], [], "k:", lw=1.2, label="mode: rotation (dotted radius, from the horizontal)")


def fig5(sizes: dict, fits: dict, stats: dict, out: Path) -> Path:
    """N_avg(m) against m per packing with its quadratic fit (left), and N_avg(m) / m^2
    (right), which parts the packings where they differ; packings whose N_avg(m) agree
    within 1 % at every m (equal Γ) are named on the right panel, since their points lie on
    one another."""
    names = list(sizes)
    fig, axes = _panels(2, width=4.0, height=3.6, legend_rows=len(names))
    mm = np.linspace(1, max(max(v) for v in sizes.values()), 100)
    handles, labels = [], []
    for i, name in enumerate(names):
        n_avg = sizes[name]
        m = np.array(sorted(n_avg))
        n = np.array([n_avg[k] for k in m])
        a, b, c = fits[name]
        style = dict(color=colour(i), mfc="none", ms=5 + 2 * i)
        mark, = axes[0][0].plot(m, n, MARKERS[i % len(MARKERS)], **style)
        line, = axes[0][0].plot(mm, np.polyval(fits[name], mm), "-", color=colour(i), lw=0.9)
        axes[0][1].plot(m, n / m**2, MARKERS[i % len(MARKERS)] + "-", lw=0.9, **style)
        handles.append((mark, line))
        info = stats.get(name)
        label = title(name, info)
        labels.append(f"{label}: fit {a:.2f} m² {b:+.2f} m {c:+.2f}")
    notes = []
    for i, p in enumerate(names):
        for q in names[i + 1:]:
            common = sorted(set(sizes[p]) & set(sizes[q]))
            gap = max(abs(sizes[p][k] / sizes[q][k] - 1) for k in common)
            if gap < 0.01:
                notes.append(f"{title(q, stats.get(q)).split(',')[0]} "
                             f"{describe(stats.get(q)).split(',')[0]} on\n"
                             f"{describe(stats.get(p)).split(',')[0]}: within "
                             f"{100 * gap:.1f} %")
    if notes:
        axes[0][1].text(0.97, 0.04, "\n".join(notes), transform=axes[0][1].transAxes,
                        ha="right", va="bottom", fontsize=7)
    axes[0][0].set_ylabel("N_avg(m)")
    axes[0][0].set_title("inner particles per sub-assembly (Fig. 5)", fontsize=9)
    axes[0][1].set_ylabel("N_avg(m) / m²")
    axes[0][1].set_title("the same over m²", fontsize=9)
    for ax in axes[0]:
        ax.set_xlabel("sub-assembly order m")
        ax.grid(alpha=0.3)
    return _save(fig, out, "fig5_subassembly_size.png", (handles, labels), 1)


def fig6(runs: list[Run], stats: dict, out: Path, kt: float = 0.5) -> Path:
    """Energy- and stress-based G against m (m = 0: the uniform strain), exact value."""
    fig, axes = _panels(len(runs), title_lines=2)
    for ax, run in zip(axes[0], runs):
        exact = run.value("G", kt, **EXACT)
        for predictor, style in (("stress", dict(color="tab:red", marker="o")),
                                 ("energy", dict(color="tab:green", marker="s"))):
            m, g = analysis.orders_curve(run, "G", predictor, kt=kt)
            ax.plot(m, g, lw=1.2, label=f"{predictor}-based", **style)
        ax.axhline(exact, **EXACT_STYLE)
        eq21 = run.value("G", kt, **EQ21)
        ax.plot([0], [eq21], "x", color="0.3", ms=8, label="uniform strain, Eq. 21 (m = 0)")
        ax.set_xlabel(ORDER_LABEL)
        ax.set_ylabel("G/kn")
        ax.set_title(f"{title(run.packing, stats.get(run.packing), lines=2)}, kt/kn = {kt:g}",
                     fontsize=8.5)
        ax.grid(alpha=0.3)
    return _save(fig, out, "fig6_energy_stress.png", axes[0][0].get_legend_handles_labels(), 4)


def _marked(ax, kt, values, exact_kt, exact, colour_, label, **style):
    """A prediction's curve with its points below the exact value drawn hollow."""
    ax.plot(kt, values, "-", color=colour_, lw=1.0, label=label, **style)
    ref = {float(k): v for k, v in zip(exact_kt, exact)}
    below = np.array([v < ref.get(float(k), -np.inf) for k, v in zip(kt, values)], dtype=bool)
    ax.plot(kt[~below], values[~below], "o", ms=3.5, color=colour_)
    if below.any():
        ax.plot(kt[below], values[below], "o", ms=5, mfc="white", color=colour_)


def fig7(runs: list[Run], stats: dict, out: Path, orders=(1, 2, 3, 4)) -> Path:
    """K and G against kt/kn (exact, Eq. 21, m = 1-4 stress-based; hollow points: below the
    exact value), and below them the signed relative deviations from the exact value (a
    symmetric log axis, linear within +-1 %), where differences of 1 % show."""
    fig, axes = _panels(len(runs), rows=4, height=2.7, legend_rows=2, title_lines=2, left=0.95)
    for col, run in enumerate(runs):
        for row, quantity in enumerate(("K", "G")):
            ax = axes[row][col]
            kt, exact = run.curve(quantity, **EXACT)
            ax.plot(kt, exact, **EXACT_STYLE)
            ax.plot(*run.curve(quantity, **EQ21), **EQ21_STYLE)
            for m in orders:
                _marked(ax, *run.curve(quantity, **subassembly(m)), kt, exact,
                        ORDER_COLOURS[m], f"m = {m} (stress-based)")
            ax.set_ylabel(f"{quantity}/kn")
            dev = axes[row + 2][col]
            dev.axhline(0.0, color=EXACT_COLOUR, lw=1.8)
            dev.plot(*analysis.signed_deviation(run, quantity, EQ21), **{**EQ21_STYLE,
                                                                          "label": None})
            for m in orders:
                k, d = analysis.signed_deviation(run, quantity, subassembly(m))
                dev.plot(k, d, "-o", ms=3, lw=1.0, color=ORDER_COLOURS[m])
            dev.set_yscale("symlog", linthresh=1.0)
            dev.yaxis.set_major_formatter(ticker.FuncFormatter(lambda v, _: f"{v:g} %"))
            dev.set_ylabel(f"{quantity} - {quantity}_exact, % of it")
            if row == 0:
                ax.set_title(title(run.packing, stats.get(run.packing), lines=2), fontsize=8.5)
        for ax in axes[:, col]:
            ax.set_xlim(0, 1.02)
            ax.grid(alpha=0.3)
        axes[-1][col].set_xlabel("kt/kn")
    handles, labels = axes[0][0].get_legend_handles_labels()
    below, = axes[0][0].plot([], [], "o", ms=5, mfc="white", color="0.3")
    return _save(fig, out, "fig7_moduli.png", (handles + [below], labels + [BELOW_LABEL]), 4)


def fig8(runs: list[Run], stats: dict, out: Path, kt: float = 0.5) -> Path:
    """G against m with the local and the average contact stiffness (Eqs. 16, 24)."""
    runs = [r for r in runs if r.orders(stiffness="average")]
    fig, axes = _panels(max(len(runs), 1), legend_rows=2, title_lines=2)
    styles = {("local", "stress"): dict(color="tab:red", marker="o", ls="-"),
              ("average", "stress"): dict(color="tab:purple", marker="^", ls="-"),
              ("local", "energy"): dict(color="tab:red", marker="o", ls=":", mfc="none"),
              ("average", "energy"): dict(color="tab:purple", marker="^", ls=":", mfc="none")}
    for ax, run in zip(axes[0], runs):
        for (stiffness, predictor), style in styles.items():
            m, g = analysis.orders_curve(run, "G", predictor, stiffness=stiffness, kt=kt)
            ax.plot(m, g, lw=1.2, label=f"{stiffness} stiffness, {predictor}-based", **style)
        ax.axhline(run.value("G", kt, **EXACT), **EXACT_STYLE)
        ax.set_xlabel(ORDER_LABEL)
        ax.set_ylabel("G/kn")
        ax.set_title(f"{title(run.packing, stats.get(run.packing), lines=2)}, kt/kn = {kt:g}",
                     fontsize=8.5)
        ax.grid(alpha=0.3)
    return _save(fig, out, "fig8_average_stiffness.png", axes[0][0].get_legend_handles_labels(),
                 3)


def fig9(runs: list[Run], stats: dict, out: Path, bounds: dict | None = None) -> Path:
    """Log-log K and G against kt/kn (exact, Eq. 21), the kt = 0 value as a level, and the
    lower bound on K from the packing's contact forces (granfem.paper.bounds) where those
    balance on the modelled network (a panel without it says why). Every y axis spans whole
    decades, at least one."""
    fig, axes = _panels(len(runs), rows=2, height=3.0, legend_rows=2, title_lines=3)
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
                          label="lower bound K_s from the contact forces (where they balance)")
            elif quantity == "K":
                why = ("no lower bound: the file's forces do not balance\non the filtered "
                       f"network (largest resultant {bound['imbalance']:.2g} <|fn|>)"
                       if bound is not None else "no lower bound: the file stores no forces")
                ax.text(0.97, 0.04, why, transform=ax.transAxes, ha="right", va="bottom",
                        fontsize=6.5, color="tab:green")
            if zero:
                ax.axhline(zero, color="tab:purple", ls="-.", lw=1.0, label="exact at kt = 0")
            ax.set_xlabel("kt/kn")
            ax.set_ylabel(f"{quantity}/kn")
            ax.grid(alpha=0.3, which="major")
            _log_axis(ax, "y")
            _log_axis(ax, "x")
            if row == 0:
                ax.set_title(f"{title(run.packing, stats.get(run.packing), lines=2)}\n"
                             f"{_fig9_note(run)}", fontsize=8)
    return _save(fig, out, "fig9_small_kt.png", _unique_handles(axes), 3)


def _fig9_note(run: Run) -> str:
    """The slope of K at small kt and K(1)/K(kt -> 0), for a panel's title."""
    slope = analysis.small_kt_slope(run, "K")
    ratio = analysis.stiffness_ratios(run, "K")
    text = [f"K slope {slope:.3f} (kt/kn 1e-6 to 1e-3)"] if slope is not None else []
    if ratio.get("ratio_to_0"):
        text.append(f"K(1)/K(0) = {ratio['ratio_to_0']:.3g}")
    elif ratio.get("ratio_to_smallest_kt"):
        text.append(f"K(1)/K({ratio['smallest_kt']:g}) = {ratio['ratio_to_smallest_kt']:.3g}")
    return ", ".join(text)


def fig10(runs: list[Run], stats: dict, out: Path) -> Path:
    """G/K of the exact moduli against kt/kn, one curve per packing."""
    fig, ax = plt.subplots(figsize=(6.4, 4.0 + LEGEND_ROW * _legend_rows(len(runs), 2)))
    _layout(fig, _legend_rows(len(runs), 2))
    for i, run in enumerate(runs):
        ratio = analysis.shear_over_bulk(run)
        kt, gk = np.array(ratio["kt"]), np.array(ratio["G_over_K"], dtype=float)
        pos = (kt > 0) & np.isfinite(gk)
        ax.semilogx(kt[pos], gk[pos], "-o", ms=3, color=colour(i),
                    label=title(run.packing, stats.get(run.packing)))
    ax.set_xlabel("kt/kn")
    ax.set_ylabel("G/K (exact)")
    ax.grid(alpha=0.3, which="major")
    _log_axis(ax, "x")
    return _save(fig, out, "fig10_G_over_K.png", ax.get_legend_handles_labels(), 2)
