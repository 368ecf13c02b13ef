"""``tables.md``: each of our numbers beside the paper's (granfem.paper.reference), from the
summary of granfem.paper.tables."""

from __future__ import annotations

from granfem.paper import reference


def _pct(value, digits=1) -> str:
    return "-" if value is None else f"{value:.{digits}f} %"


def _num(value, fmt=".3g") -> str:
    return "-" if value is None else format(value, fmt)


def _table(header: list[str], rows: list[list]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return lines + [""]


def packings_section(summary: dict) -> list[str]:
    rows = []
    for name, s in summary["packings"].items():
        paper = reference.PACKINGS.get(reference.family(name), {})
        rattlers = paper.get("rattlers_no_contact")
        rows.append([name, s["N"], f"{s['coordination']:.3f} ({_num(paper.get('coordination'))})",
                     f"{s['packing_fraction']:.3f} ({_num(paper.get('packing_fraction'))})",
                     f"{s['packing_fraction_active']:.3f}",
                     f"{100 * s['rattlers_no_contact']:.1f} % "
                     f"({_pct(None if rattlers is None else 100 * rattlers, 0)})",
                     f"{100 * s['rattlers_after_filtering']:.1f} %",
                     f"{s['filter_removed_percent']:.2f} % "
                     f"({_pct(paper.get('filter_removed_percent'))})",
                     f"{s['fabric_anisotropy']:.3f}", _num(s.get("pressure"), ".2e"),
                     f"{s.get('protocol')}, mu {s.get('mu')}"])
    return ["## Packings (Section 4), ours (paper's)", "",
            "Γ after rattlers and filtering; η of all disks (and of the disks with contacts); "
            "rattlers as the paper counts them (particles without contacts) and after "
            "filtering; contacts removed by the Section 4 filtering.", ""] + _table(
        ["packing", "N", "Γ", "η", "η (with contacts)", "rattlers: no contact",
         "rattlers: after filtering", "removed by filtering", "fabric anisotropy", "P/kn",
         "history"], rows)


def deviation_section(summary: dict) -> list[str]:
    lines = ["## Section 5.2: average relative deviation from the exact moduli "
             "(stress-based, ours (paper's))", ""]
    for rng, what in (("all", "every kt/kn of the moduli scene"),
                      ("kt_at_least_0.1", "kt/kn >= 0.1")):
        rows = []
        for name, table in summary["deviation"].items():
            t = table[rng]
            for q in ("K", "G"):
                paper = reference.DEVIATION.get((reference.family(name), q), {})
                rows.append([name, q] + [f"{_pct(t[q].get(m))} ({_pct(paper.get(m), 0)})"
                                         for m in (2, 3, 4)]
                            + [_pct(t[q]["eq21"]), _pct(t[q]["affine"])])
        ratios = next(iter(summary["deviation"].values()))[rng]["ratios"] if rows else []
        lines += [f"Over {what}: kt/kn = {', '.join(f'{r:g}' for r in ratios)}.", ""]
        lines += _table(["packing", "modulus", "m = 2", "m = 3", "m = 4", "uniform strain Eq. 21",
                         "uniform strain, actual contacts"], rows)
    paper = reference.UNIFORM_STRAIN_G_DEVIATION["G353"]
    for name, table in summary["deviation"].items():
        if reference.family(name) == "G353":
            lines += [f"Uniform-strain G at Γ 3.53 ({name}): {_pct(table['all']['G']['eq21'])} "
                      f"(Eq. 21), {_pct(table['all']['G']['affine'])} (actual contacts); the "
                      f"paper: {paper:.0f} %.", ""]
    lines += ["Stress-based predictions below the exact value (m = 1-4; Section 5.2: 'may drop "
              "below the true DEM-value', 'slightly' in the paper at its lowest ratio):", ""]
    rows = [[name, r["quantity"], r["order"], f"{r['kt_over_kn']:g}",
             f"{r['deviation_percent']:+.2f} %"]
            for name, table in summary.get("below_exact", {}).items() for r in table]
    lines += _table(["packing", "modulus", "m", "kt/kn", "deviation"], rows) if rows else [
        "none", ""]
    bad = {k: v for k, v in summary["energy_bound_violations"].items() if v}
    lines += [f"Energy-based predictions below the exact value (Eq. 9 violated): "
              f"{sum(len(v) for v in bad.values())} "
              f"({', '.join(bad) if bad else 'none in any run'}).", ""]
    return lines


def stiffness_section(summary: dict) -> list[str]:
    rows = []
    for name, s in summary["stiffness"].items():
        fam = reference.family(name)
        slope_ref = reference.SMALL_KT_SLOPE.get(fam)
        ratio_ref = reference.K_RATIO.get(fam)
        k = s["K"]
        paper_ratio = f"~{ratio_ref:g}" if ratio_ref else "-"
        rows.append([name, f"{_num(s['K_slope'], '.3f')} ({_num(slope_ref)})",
                     _num(s["G_slope"], ".3f"), _num(k["at_0"], ".4g"),
                     _num(k.get("at_smallest_kt"), ".4g"), _num(k["at_1"], ".4g"),
                     f"{_num(k['ratio_to_0'])} ({paper_ratio})",
                     _num(k.get("ratio_to_smallest_kt")),
                     _num(s["G_over_K"]["small_kt_mean"], ".4f"),
                     _pct(None if s["G_over_K"]["small_kt_relative_spread"] is None
                          else 100 * s["G_over_K"]["small_kt_relative_spread"], 2),
                     f"{s['kt0_floppy_modes_exact']} / {s['kt0_floppy_modes_mumps']} / "
                     f"{s['kt0_maxwell']}",
                     _num(((s.get("force_bound") or {}).get("K_lower") or [None])[0], ".4g"),
                     _num((s.get("force_bound") or {}).get("ratio_limit"), ".3g")])
    return ["## Section 5.5, Figs. 9 and 10: the limit kt -> 0, ours (paper's)", "",
            "Slope of log K against log kt/kn from 1e-6 to 1e-3; K/kn at kt = 0 (central "
            "forces), at the smallest kt > 0 and at kt/kn = 1; G/K at kt/kn <= 1e-4 and its "
            "spread there; floppy modes at kt = 0: exact (generic count, "
            "granfem.model.rigidity) / MUMPS null pivots / Maxwell; K_s(0): the lower bound on "
            "K at kt = 0 from the packing's own contact forces (granfem.paper.bounds; 0 where "
            "the normal forces alone do not balance, frictional histories; '-' where the forces "
            "do not balance on the filtered network, the filter having removed loaded "
            "contacts), and the largest K(1)/K(0) it allows, K_Eq21 / K_s(0).", ""] + _table(
        ["packing", "K slope", "G slope", "K(0)", "K(smallest kt)", "K(1)", "K(1)/K(0)",
         "K(1)/K(smallest kt)", "G/K, kt <= 1e-4", "G/K spread", "floppy exact / MUMPS / Maxwell",
         "K_s(0): bound from the forces", "K(1)/K(0) at most"],
        rows)


def orders_section(summary: dict) -> list[str]:
    lines = ["## Fig. 5: N_avg(m) (particles solved per sub-assembly) and its quadratic fit", ""]
    rows = [[name] + [f"{v['N_avg'][m]:.1f}" for m in sorted(v["N_avg"])]
            + ["{:.3f} m² {:+.3f} m {:+.3f}".format(*v["fit"])]
            for name, v in summary["subassembly_size"].items()]
    orders = sorted(next(iter(summary["subassembly_size"].values()))["N_avg"]) if rows else []
    lines += _table(["packing"] + [f"m = {m}" for m in orders] + ["fit"], rows)
    lines += ["## Fig. 6 (Section 5.1): G/kn against m at kt/kn = 0.5", ""]
    for name, f in summary["fig6"].items():
        lines += [f"{name}: exact {f['exact']:.5g}; stress-based "
                  + ", ".join(f"m={m} {v:.5g}" for m, v in zip(f["orders"], f["stress"]))
                  + "; energy-based " + ", ".join(f"m={m} {v:.5g}" for m, v in
                                                  zip(f["orders"], f["energy"]))
                  + f". Energy-based above the exact value at every m (Eq. 9): "
                  f"{f['energy_above_exact']}; stress-based above it for m <= 4 (the paper's "
                  f"Fig. 6: yes): {f['stress_above_exact_to_m4']}, below it at m = "
                  f"{f['stress_below_exact_at'] or 'none'}; stress-based the closer at every m "
                  f"(paper: generally): {f['stress_closer']}.", ""]
    return lines


def pinv_section(summary: dict) -> list[str]:
    lines = ["## Section 5.4: pseudo-inverse on the unfiltered network against filtering", "",
             f"Relative difference (pinv - filter) / filter of the sub-assembly moduli (paper: "
             f"smaller than {reference.PINV_DIFFERENCE_PERCENT} %), and each prediction's error "
             f"against its own network's exact value (unfiltered / filtered); the exact rows "
             f"compare the exact moduli of the two networks.", ""]
    rows = [[name, f"{r['kt_over_kn']:g}", r["order"], r["predictor"],
             _pct(r["K_difference_percent"], 3), _pct(r["G_difference_percent"], 3),
             f"{_pct(r.get('K_error_pinv_percent'), 2)} / "
             f"{_pct(r.get('K_error_filter_percent'), 2)}",
             f"{_pct(r.get('G_error_pinv_percent'), 2)} / "
             f"{_pct(r.get('G_error_filter_percent'), 2)}"]
            for name, table in summary["pinv"].items() for r in table]
    lines += _table(["packing", "kt/kn", "m", "predictor", "K: pinv vs filter",
                     "G: pinv vs filter", "K error: pinv / filter",
                     "G error: pinv / filter"], rows)
    rows = [[name, f"{r['kt_over_kn']:g}", f"{r.get('floppy_modes_exact_pinv')} / "
             f"{r.get('null_pivots_pinv')}", f"{r.get('floppy_modes_exact_filter')} / "
             f"{r.get('null_pivots_filter')}"]
            for name, table in summary["pinv"].items() for r in table if r["order"] == "exact"]
    return lines + ["Is the network a mechanism? Floppy modes of the global matrix: exact "
                    "(generic) count / MUMPS null pivots ('None': not counted, no sign of one).",
                    ""] + _table(["packing", "kt/kn", "unfiltered (pinv)", "filtered"], rows)


def conditioning_section(summary: dict) -> list[str]:
    """Fig. 4: the patches' condition numbers before filtering (the pinv scenes)."""
    if not summary.get("conditioning"):
        return []
    lines = ["## Fig. 4: condition numbers of the sub-assembly matrices before filtering", "",
             "λmax/λmin of every patch matrix (Eq. 16's left-hand side) of the pinv scenes "
             "(every contact kept); singular: λmin <= 0 in double precision; the paper's "
             f"near-singular patch: {reference.FIG4_CONDITION:g} at m = "
             f"{reference.FIG4_ORDER}.", ""]
    rows = []
    for name, c in summary["conditioning"].items():
        for m, o in c["orders"].items():
            q = o["quantiles"]
            rows.append([name, f"{c['kt_over_kn']:g}", m, o["patches"], _num(q["median"]),
                         _num(q["p90"]), _num(q["p99"]), _num(q["max"]), o["count_above_1e8"],
                         o["count_singular"]])
    lines += _table(["packing", "kt/kn", "m", "patches", "median", "90 %", "99 %", "max",
                     "> 1e8", "singular"], rows)
    for name, c in summary["conditioning"].items():
        w = c["worst_patch"]
        if w:
            lines += [f"{name}, worst patch at m = {w['order']}: centre node {w['centre']}, "
                      f"N = {w['N']}, λmax/λmin = {_num(w['condition'])}"
                      f"{' (numerically singular)' if w['singular'] else ''} (the record: "
                      f"{_num(w['recorded_condition'])}); its smallest mode is "
                      f"{100 * w['rotation_share']:.0f} % rotation (R̄² w² of |v|²)"
                      + ("" if w["normal_energy_share"] is None else
                         f", {100 * w['normal_energy_share']:.0f} % of its energy in normal "
                         f"springs") + ".", ""]
    return lines


def timing_section(timings: list[dict]) -> list[str]:
    rows = [[t["scene"], f"{t['seconds']:.1f}", t.get("ranks", ""), t.get("when", ""),
             t.get("state", "")] for t in timings]
    total = sum(t["seconds"] for t in timings)
    return ["## Time of the scenes (wall seconds of the run that computed each)", ""] + _table(
        ["scene", "s", "ranks", "when", "state"], rows) + [
        f"Total over the scenes: {total:.1f} s (the whole process adds start-up, reading and "
        f"drawing: docs/paper.md gives measured totals).", ""]


def render(summary: dict, timings: list[dict], quick: bool) -> str:
    scale = "2,000-disk packings (--quick)" if quick else "paper-scale packings (50,000 disks)"
    lines = [f"# Kruyt et al. (JMPS) reproduced by granfem: {scale}", "",
             "Generated by `python -m granfem paper`; each of our numbers is followed by the "
             "paper's in brackets where the paper states one. docs/paper.md discusses them.", ""]
    for section in (packings_section, deviation_section, stiffness_section, orders_section,
                    pinv_section, conditioning_section):
        lines += section(summary)
    if summary.get("prestress"):
        from granfem.paper.prestressed import markdown as prestress_section

        lines += prestress_section(summary["prestress"])
    lines += timing_section(timings)
    return "\n".join(lines)
