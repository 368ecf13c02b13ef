"""The paper's tables from our runs: CSV files and ``tables.md``, which sets each of our numbers
beside the paper's (granfem.paper.reference). ``summary`` is the dictionary both are made
from (and what the tests check)."""

from __future__ import annotations

import csv
import io
from pathlib import Path

from granfem.paper import analysis, reference
from granfem.paper.collect import matching


def summary(runs: dict, packing_stats: dict, structure: dict, sizes: dict,
            fits: dict, bounds: dict | None = None) -> dict:
    """Every derived number, by table (JSON-serialisable)."""
    out = {"packings": {name: {**packing_stats[name], **structure.get(name, {})}
                        for name in packing_stats},
           "subassembly_size": {name: {"N_avg": sizes[name], "fit": list(fits[name])}
                                for name in sizes}}
    out["deviation"] = {run.packing: {"all": analysis.deviation_table(run),
                                      "kt_at_least_0.1": analysis.deviation_table(run,
                                                                                  kt_min=0.1)}
                        for run in runs.get("moduli", [])}
    out["energy_bound_violations"] = {run.packing: analysis.energy_bound_violations(run)
                                      for run in runs.get("moduli", []) + runs.get("orders", [])}
    stiffness = {}
    for run in runs.get("stiffness", []):
        zero = run.select(method="global", predictor="stress", kt_over_kn=0.0)
        stiffness[run.packing] = {
            "K_slope": analysis.small_kt_slope(run, "K"),
            "G_slope": analysis.small_kt_slope(run, "G"),
            "K": analysis.stiffness_ratios(run, "K"), "G": analysis.stiffness_ratios(run, "G"),
            "G_over_K": analysis.shear_over_bulk(run),
            "kt0_floppy_modes_mumps": zero[0].get("floppy_modes") if zero else None,
            "kt0_floppy_modes_exact": zero[0].get("floppy_modes_exact") if zero else None,
            "kt0_maxwell": zero[0].get("maxwell_floppy_modes") if zero else None,
            "force_bound": (bounds or {}).get(run.packing)}
    out["stiffness"] = stiffness
    out["fig6"] = {run.packing: analysis.fig6_checks(run) for run in runs.get("orders", [])}
    out["below_exact"] = {run.packing: analysis.below_exact(run)
                          for run in runs.get("moduli", [])}
    out["conditioning"] = {run.packing: _conditioning(run) for run in runs.get("pinv", [])
                           if analysis.conditioning(run, reference.FIG4_KT)}
    out["pinv"] = {}
    for run in runs.get("pinv", []):
        filtered = matching(runs.get("moduli", []), run.packing)
        if filtered is not None:
            out["pinv"][run.packing] = analysis.pinv_against_filter(run, filtered)
    return out


def _conditioning(run) -> dict:
    """Fig. 4's numbers: per order the condition quantiles, counts and the worst patch, and
    the worst patch of the paper's order rebuilt (its mode's shares)."""
    table = analysis.conditioning(run, reference.FIG4_KT)
    patch = analysis.worst_patch(run, reference.FIG4_ORDER, reference.FIG4_KT)
    keep = ("order", "centre", "N", "condition", "singular", "recorded_condition", "lambda_min",
            "lambda_max", "rotation_share", "normal_energy_share")
    return {"kt_over_kn": reference.FIG4_KT,
            "orders": {m: {k: v for k, v in c.items() if k != "histogram"}
                       for m, c in table.items()},
            "worst_patch": None if patch is None else {k: patch[k] for k in keep}}


def _csv(rows: list[dict]) -> str:
    if not rows:
        return ""
    buf = io.StringIO()
    names = list(rows[0])
    for row in rows[1:]:
        names += [k for k in row if k not in names]
    writer = csv.DictWriter(buf, fieldnames=names, lineterminator="\n")
    writer.writeheader()
    writer.writerows([{k: _cell(v) for k, v in row.items()} for row in rows])
    return buf.getvalue()


def _cell(value):
    if isinstance(value, float):
        return f"{value:.6g}"
    return "" if value is None else value


def write_csv(summary_: dict, runs: dict, out: Path) -> list[Path]:
    """One CSV per table in ``out``."""
    out = Path(out)
    tables = {
        "packings.csv": [{"packing": k, **v} for k, v in summary_["packings"].items()],
        "subassembly_size.csv": [{"packing": k, "order": m, "N_avg": n}
                                 for k, v in summary_["subassembly_size"].items()
                                 for m, n in v["N_avg"].items()],
        "deviation.csv": [{"packing": k, "kt_range": rng, "quantity": q, "method": m,
                           "ours_percent": v[rng][q][m],
                           "paper_percent": reference.DEVIATION.get(
                               (reference.family(k), q), {}).get(m)}
                          for k, v in summary_["deviation"].items()
                          for rng in ("all", "kt_at_least_0.1") for q in ("K", "G")
                          for m in (2, 3, 4, "eq21", "affine") if m in v[rng][q]],
        "stiffness.csv": [{"packing": k, "K_slope": v["K_slope"], "G_slope": v["G_slope"],
                           "K_at_0": v["K"]["at_0"], "K_at_1": v["K"]["at_1"],
                           "K_ratio_1_to_0": v["K"]["ratio_to_0"],
                           "K_ratio_1_to_smallest_kt": v["K"].get("ratio_to_smallest_kt"),
                           "G_ratio_1_to_smallest_kt": v["G"].get("ratio_to_smallest_kt"),
                           "G_over_K_small_kt": v["G_over_K"]["small_kt_mean"],
                           "floppy_modes_exact_kt0": v["kt0_floppy_modes_exact"],
                           "floppy_modes_mumps_kt0": v["kt0_floppy_modes_mumps"],
                           "maxwell_kt0": v["kt0_maxwell"],
                           "K_lower_bound_kt0": ((v["force_bound"] or {}).get("K_lower")
                                                 or [None])[0],
                           "K_ratio_limit": (v["force_bound"] or {}).get("ratio_limit"),
                           "force_imbalance_normal_only": (v["force_bound"] or {}).get(
                               "imbalance_normal_only")}
                          for k, v in summary_["stiffness"].items()],
        "pinv_vs_filter.csv": [{"packing": k, **row} for k, rows in summary_["pinv"].items()
                               for row in rows],
        "moduli.csv": [{"packing": run.packing, "study": study, **{
            key: rec.get(key) for key in ("kt_over_kn", "method", "order", "predictor",
                                          "stiffness", "K", "G", "error_K", "error_G",
                                          "floppy_modes", "floppy_modes_exact",
                                          "maxwell_floppy_modes", "residual_force",
                                          "residual_moment", "wall_s")}}
            for study, group in runs.items() for run in group for rec in run.records],
    }
    paths = []
    for name, rows in tables.items():
        path = out / name
        path.write_text(_csv(rows))
        paths.append(path)
    return paths


def markdown(summary_: dict, timings: list[dict], quick: bool) -> str:
    """tables.md (granfem.paper.markdown): our numbers beside the paper's."""
    from granfem.paper.markdown import render

    return render(summary_, timings, quick)
