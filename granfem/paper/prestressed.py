"""Beyond the paper: what the geometric stiffness of the initial forces (contact.prestress,
docs/prestress.md) does to Figs. 7, 9 and 10. The ``prestress`` scenes are the stiffness
scenes with prestress, the ``moduliprestress`` ones three ratios of the moduli scenes.

Figures ``fig7_prestress.png``, ``fig9_prestress.png``, ``fig10_prestress.png`` set each
packing's curves with prestress beside those without; points where the prestressed network
is unstable (negative pivots of the factorisation) are drawn hollow and listed."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from granfem.paper import analysis
from granfem.paper.collect import EXACT, Run, matching, subassembly


def unstable_ratios(run: Run) -> list[float]:
    """kt/kn at which the prestressed global matrix had negative pivots."""
    return sorted({float(r["kt_over_kn"]) for r in run.select(**EXACT)
                   if (r.get("negative_pivots") or 0) > 0})


def comparison(with_: Run, without: Run) -> dict:
    """The numbers of the prestress table for one packing."""
    unstable = unstable_ratios(with_)
    stable = [k for k in with_.ratios(**EXACT) if k not in unstable]
    out = {"unstable_kt": unstable,
           "stable_from": min((k for k in stable if all(u < k for u in unstable)), default=None)}
    for quantity in ("K", "G"):
        for label, run in (("with", with_), ("without", without)):
            ratios = analysis.stiffness_ratios(run, quantity)
            out[f"{quantity}_{label}"] = {"at_0": ratios["at_0"], "at_1": ratios["at_1"],
                                          "ratio_to_0": ratios["ratio_to_0"]}
    out["G_over_K_with"] = analysis.shear_over_bulk(with_)["small_kt_mean"]
    out["G_over_K_without"] = analysis.shear_over_bulk(without)["small_kt_mean"]
    return out


def deviations(with_: Run, orders=(2, 3, 4)) -> dict:
    """Section 5.2's average relative deviation of m = 2-4 over the scene's ratios, with
    prestress in the exact value and in the predictions alike."""
    return {q: {m: float(np.mean(analysis.relative_deviation(with_, q, subassembly(m))))
                for m in orders} for q in ("K", "G")}


def summary(runs: dict) -> dict:
    out = {"stiffness": {}, "deviation": {}}
    for run in runs.get("prestress", []):
        base = matching(runs.get("stiffness", []), run.packing)
        if base is not None:
            out["stiffness"][run.packing] = comparison(run, base)
    for run in runs.get("moduliprestress", []):
        # the stable ratios only: where the prestressed network is unstable there is no
        # exact modulus to compare with
        keep = set(run.ratios(**EXACT)) - set(unstable_ratios(run))
        stable = Run(scene=run.scene, records=[r for r in run.records
                                               if r["kt_over_kn"] in keep])
        out["deviation"][run.packing] = {"with": deviations(stable), "ratios": sorted(keep),
                                         "unstable_kt": unstable_ratios(run)}
        base = matching(runs.get("moduli", []), run.packing)
        if base is not None:
            base_rows = [r for r in base.records if r["kt_over_kn"] in keep]
            out["deviation"][run.packing]["without"] = deviations(
                Run(scene=base.scene, records=base_rows))
    return out


def draw(runs: dict, coordinations: dict, out: Path) -> list[Path]:
    """The three figures (those whose scenes ran)."""
    from granfem.paper import figures

    drawn = []
    pairs = [(r, matching(runs.get("stiffness", []), r.packing))
             for r in runs.get("prestress", [])]
    pairs = [(a, b) for a, b in pairs if b is not None]
    if pairs:
        drawn += [fig9(pairs, coordinations, out, figures),
                  fig10(pairs, coordinations, out, figures)]
    sevens = [(r, matching(runs.get("moduli", []), r.packing))
              for r in runs.get("moduliprestress", [])]
    sevens = [(a, b) for a, b in sevens if b is not None]
    if sevens:
        drawn.append(fig7(sevens, coordinations, out, figures))
    return drawn


UNSTABLE_LABEL = "unstable with prestress (negative pivots): no equilibrium modulus"


def _curve(ax, run, quantity, style, label, loglog=True, what=EXACT):
    """A curve through the stable ratios only; at the unstable ones (negative pivots of the
    prestressed global matrix) hollow points, labelled once."""
    kt, values = run.curve(quantity, **what)
    unstable = set(unstable_ratios(run))
    ok = (kt > 0) & (values > 0) if loglog else np.isfinite(values)
    good = ok & np.array([k not in unstable for k in kt], dtype=bool)
    bad = ok & ~good
    plot = ax.loglog if loglog else ax.plot
    plot(kt[good], values[good], label=label, **style)  # the line through stable points only
    if bad.any():
        ax.plot(kt[bad], values[bad], "o", mfc="white", color=style["color"], ms=6,
                label=UNSTABLE_LABEL)


def fig9(pairs, stats, out, figures) -> Path:
    fig, axes = figures._panels(len(pairs), rows=2, height=3.0, legend_rows=1, title_lines=2)
    for col, (with_, without) in enumerate(pairs):
        for row, quantity in enumerate(("K", "G")):
            ax = axes[row][col]
            _curve(ax, without, quantity, {"color": figures.EXACT_COLOUR, "lw": 1.8,
                                           "marker": ".", "ls": "-"},
                   "exact, the paper's model")
            _curve(ax, with_, quantity, {"color": "tab:red", "lw": 1.4, "marker": ".",
                                         "ls": "--"}, "exact, with prestress")
            ax.set_xlabel("kt/kn")
            ax.set_ylabel(f"{quantity}/kn")
            ax.grid(alpha=0.3, which="major")
            figures._log_axis(ax, "y")
            figures._log_axis(ax, "x")
            if row == 0:
                ax.set_title(figures.title(with_.packing, stats.get(with_.packing), lines=2),
                             fontsize=8.5)
    return figures._save(fig, out, "fig9_prestress.png", figures._unique_handles(axes), 3)


def fig10(pairs, stats, out, figures) -> Path:
    import matplotlib.pyplot as plt

    rows = figures._legend_rows(2 * len(pairs), 2)
    fig, ax = plt.subplots(figsize=(6.4, 4.0 + figures.LEGEND_ROW * rows))
    figures._layout(fig, rows)
    for i, (with_, without) in enumerate(pairs):
        for run, ls, label in ((without, "-", ""), (with_, "--", ", prestress")):
            ratio = analysis.shear_over_bulk(run)
            kt, gk = np.array(ratio["kt"]), np.array(ratio["G_over_K"], dtype=float)
            stable = np.array([k not in set(unstable_ratios(run)) for k in kt], dtype=bool)
            pos = (kt > 0) & np.isfinite(gk) & (gk > 0) & stable
            ax.semilogx(kt[pos], gk[pos], ls, marker=".", color=figures.colour(i),
                        label=figures.title(run.packing, stats.get(run.packing)) + label)
    ax.set_xlabel("kt/kn")
    ax.set_ylabel("G/K (exact; unstable points left out)")
    ax.grid(alpha=0.3, which="major")
    figures._log_axis(ax, "x")
    return figures._save(fig, out, "fig10_prestress.png", ax.get_legend_handles_labels(), 2)


def fig7(sevens, stats, out, figures) -> Path:
    """Fig. 7 with prestress: exact and m = 1-4 through the stable ratios; the unstable ones
    (negative pivots) hollow."""
    fig, axes = figures._panels(len(sevens), rows=2, height=3.0, legend_rows=4, title_lines=2)
    for col, (with_, without) in enumerate(sevens):
        for row, quantity in enumerate(("K", "G")):
            ax = axes[row][col]
            ax.plot(*without.curve(quantity, **EXACT), color=figures.EXACT_COLOUR, lw=1.0,
                    ls=":", label="exact, the paper's model")
            _curve(ax, with_, quantity, {"color": figures.EXACT_COLOUR, "lw": 1.8, "ls": "-"},
                   "exact, with prestress", loglog=False)
            for m in (1, 2, 3, 4):
                _curve(ax, with_, quantity, {"color": figures.ORDER_COLOURS[m], "lw": 1.0,
                                             "ls": "-", "marker": "o", "ms": 3},
                       f"m = {m}, with prestress", loglog=False, what=subassembly(m))
            ax.set_xlabel("kt/kn")
            ax.set_ylabel(f"{quantity}/kn")
            ax.grid(alpha=0.3)
            if row == 0:
                ax.set_title(figures.title(with_.packing, stats.get(with_.packing), lines=2),
                             fontsize=8.5)
    return figures._save(fig, out, "fig7_prestress.png", figures._unique_handles(axes), 2)


def markdown(summary_: dict) -> list[str]:
    def num(v, fmt=".4g"):
        return "-" if v is None else format(v, fmt)

    lines = ["## Beyond the paper: prestress (docs/prestress.md)", "",
             "Exact moduli with the geometric stiffness of the packing's own forces beside the "
             "paper's model; unstable: ratios with negative pivots (no equilibrium modulus).", ""]
    lines += ["| packing | K(0) without / with | K(1) without / with | K(1)/K(0) without / "
              "with | G(0) without / with | G/K at kt <= 1e-4 without / with | unstable at "
              "kt/kn | stable from |", "|---|---|---|---|---|---|---|---|"]
    for name, s in summary_["stiffness"].items():
        kw, kp, gw, gp = s["K_without"], s["K_with"], s["G_without"], s["G_with"]
        lines.append(f"| {name} | {num(kw['at_0'])} / {num(kp['at_0'])} | {num(kw['at_1'])} / "
                     f"{num(kp['at_1'])} | {num(kw['ratio_to_0'], '.3g')} / "
                     f"{num(kp['ratio_to_0'], '.3g')} | {num(gw['at_0'])} / {num(gp['at_0'])} "
                     f"| {num(s['G_over_K_without'])} / {num(s['G_over_K_with'])} | "
                     f"{', '.join(f'{k:g}' for k in s['unstable_kt']) or 'none'} | "
                     f"{num(s['stable_from'], 'g')} |")
    lines += ["", "Section 5.2's deviations of m = 2, 3, 4 (stress-based, at the prestress "
              "scene's stable ratios) without / with prestress:", "",
              "| packing | ratios | modulus | m = 2 | m = 3 | m = 4 |",
              "|---|---|---|---|---|---|"]
    for name, d in summary_["deviation"].items():
        ratios = ", ".join(f"{k:g}" for k in d["ratios"])
        for q in ("K", "G"):
            cells = [f"{d['without'][q][m]:.1f} % / {d['with'][q][m]:.1f} %"
                     if "without" in d else f"- / {d['with'][q][m]:.1f} %" for m in (2, 3, 4)]
            lines.append(f"| {name} | {ratios} | {q} | " + " | ".join(cells) + " |")
    return lines + [""]
