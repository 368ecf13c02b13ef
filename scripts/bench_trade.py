#!/usr/bin/env python
"""The speed-for-accuracy trade as a user meets it: whole processes, start to exit (issue 10).

Every measurement runs ``python -m granfem SCENE --fresh`` (under ``mpiexec -n R`` for
R > 1) on a scene that asks for one method only, and times the process; peak memory is each
rank's maximum resident set (``/usr/bin/time``), reported as the largest rank's. Errors are
relative to the global solve of the same packing and kt/kn.

    # the table: mean field, m = 1..8 and the global solve, one packing (tiled k x k)
    python scripts/bench_trade.py trade --packing inputs/packing_G408_N50000.h5 --tile 1 \\
        --ranks 1 2 --orders 1 2 3 4 5 6 7 8 --json scripts/results/trade/G408_t1.jsonl
    # a must: sub-assembly-only scene against global-only scene, paired A B A B
    python scripts/bench_trade.py pair --packing inputs/packing_G408_N50000.h5 --tile 4 \\
        --order 3 --ranks 2 --repeat 3
    # global solvers (direct and iterative) on the same matrix
    python scripts/bench_trade.py solvers --packing inputs/packing_G408_N50000.h5 --tile 2 \\
        --ranks 1 2 --json scripts/results/trade/solvers_t2.jsonl
    # start-up: a small global-only scene against the import floor, paired
    python scripts/bench_trade.py startup --repeat 7
    # the plot and the summary tables from the JSON lines
    python scripts/bench_trade.py plot scripts/results/trade/*.jsonl --out trade.png

The machine is shared and noisy: compare ratios measured within one run, and say what
else was running (``--note``, written into every JSON line).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PYTHON = str(ROOT / ".venv" / "bin" / "python")
ENV = {**os.environ, "OMPI_ALLOW_RUN_AS_ROOT": "1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1",
       "OMPI_MCA_btl_vader_single_copy_mechanism": "none",
       "OMPI_MCA_rmaps_base_oversubscribe": "1"}
FLOOR = ("import petsc4py; petsc4py.init(); from petsc4py import PETSc; "
         "import numpy, scipy.sparse; from mpi4py import MPI")

SOLVERS = {  # name -> (PETSc options without the prefix, ranks it runs on)
    "mumps-cholesky-amf": ({"mat_mumps_icntl_7": 2}, (1, 2)),
    "mumps-cholesky-amd": ({"mat_mumps_icntl_7": 0}, (1, 2)),
    "mumps-cholesky-pord": ({"mat_mumps_icntl_7": 4}, (1, 2)),
    "mumps-cholesky-qamd": ({"mat_mumps_icntl_7": 6}, (1, 2)),
    "mumps-lu": ({"pc_type": "lu"}, (1, 2)),
    "superlu_dist-lu": ({"pc_type": "lu", "pc_factor_mat_solver_type": "superlu_dist"},
                        (1, 2)),
    "cholmod-cholesky": ({"pc_type": "cholesky", "pc_factor_mat_solver_type": "cholmod"},
                         (1,)),
    "umfpack-lu": ({"pc_type": "lu", "pc_factor_mat_solver_type": "umfpack"}, (1,)),
    "petsc-cholesky": ({"pc_type": "cholesky", "pc_factor_mat_solver_type": "petsc"}, (1,)),
    "cg-gamg": ({"ksp_type": "cg", "pc_type": "gamg", "pc_gamg_agg_nsmooths": 1,
                 "pc_gamg_threshold": 0.02, "mg_levels_ksp_type": "chebyshev",
                 "mg_levels_pc_type": "jacobi", "ksp_rtol": 1e-10, "ksp_max_it": 20000},
                (1, 2)),
    "cg-hypre": ({"ksp_type": "cg", "pc_type": "hypre", "pc_hypre_type": "boomeramg",
                  "pc_hypre_boomeramg_strong_threshold": 0.5, "ksp_rtol": 1e-10,
                  "ksp_max_it": 20000}, (1, 2)),
    "cg-bjacobi-icc": ({"ksp_type": "cg", "pc_type": "bjacobi", "sub_pc_type": "icc",
                        "ksp_rtol": 1e-10, "ksp_max_it": 50000}, (1, 2)),
    "minres-gamg": ({"ksp_type": "minres", "pc_type": "gamg", "pc_gamg_agg_nsmooths": 1,
                     "pc_gamg_threshold": 0.02, "ksp_rtol": 1e-10, "ksp_max_it": 20000},
                    (1, 2)),
}


def toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + "}"
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    return repr(v)


def scene_text(packing, tile, kt, method, order=None, options=None, quantities=("K", "G")):
    """A one-method scene; ``tile`` is k (k x k copies) or (kx, ky)."""
    kx, ky = (tile, tile) if isinstance(tile, int) else tile
    if method == "global":
        analysis = 'methods = ["global"]'
    elif method == "mean_field":
        analysis = 'methods = ["mean_field"]'
    else:
        analysis = (f'methods = ["subassembly"]\norders = [{order}]\n'
                    'predictors = ["stress", "energy"]')
    text = (f'[packing]\nfile = "{Path(packing).resolve()}"\ntile = [{kx}, {ky}]\n'
            f"[contact]\nkt_over_kn = [{kt!r}]\n[analysis]\n{analysis}\n"
            f"quantities = {toml_value(list(quantities))}\n"
            f'[output]\ndir = "out"\nxdmf = false\n')
    if options:
        text += f"[solver]\noptions = {toml_value(options)}\n"
    return text


def run_scene(text: str, ranks: int, timeout: float = 3600.0) -> dict:
    """One whole process: wall seconds, the largest rank's peak RSS (MB), its records."""
    with tempfile.TemporaryDirectory(prefix="granfem-trade-") as tmp:
        tmp = Path(tmp)
        (tmp / "scene.toml").write_text(text)
        rank = "${OMPI_COMM_WORLD_RANK:-0}"
        inner = (f'exec /usr/bin/time -f %M -o "{tmp}/rss.{rank}" {PYTHON} -m granfem '
                 f'"{tmp}/scene.toml" --fresh')
        cmd = ["sh", "-c", inner] if ranks == 1 else ["mpiexec", "-n", str(ranks), "sh", "-c",
                                                        inner]
        t0 = time.perf_counter()
        try:
            out = subprocess.run(cmd, cwd=tmp, env=ENV, capture_output=True, text=True,
                                 timeout=timeout)
        except subprocess.TimeoutExpired:
            return {"wall_s": timeout, "status": "timeout"}
        wall = time.perf_counter() - t0
        rss = [int(p.read_text().split()[-1]) / 1024.0 for p in tmp.glob("rss.*")
               if p.read_text().split()]
        result = {"wall_s": wall, "peak_rss_mb": max(rss) if rss else None,
                  "status": "ok" if out.returncode == 0 else f"exit {out.returncode}"}
        if out.returncode != 0:
            result["stderr"] = out.stderr[-2000:]
            return result
        data = json.loads((tmp / "out" / "results.json").read_text())
        result["records"] = data["records"]
        result["timing"] = data["metadata"]["timing"]
        result["particles"] = data["metadata"]["packing"]["particles_in_file"]
        result["nodes"] = data["metadata"]["packing"]["particles"]
        return result


def moduli(result, predictor="stress"):
    for rec in result.get("records", []):
        if rec["predictor"] in (predictor, None):
            return rec["K"], rec["G"]
    return None, None


def emit(path, row):
    print(json.dumps({k: v for k, v in row.items() if k not in ("records", "timing")}),
          flush=True)
    if path:
        with open(path, "a") as f:
            f.write(json.dumps(row) + "\n")


def tiling(args):
    return args.tile[0] if len(args.tile) == 1 else tuple(args.tile[:2])


def cmd_trade(args):
    args.tile = tiling(args)
    methods = ["global", "mean_field"] + [f"m{m}" for m in args.orders]
    for ranks in args.ranks:
        exact = None
        for method in methods:
            order = int(method[1:]) if method.startswith("m") and method != "mean_field" else None
            name = "subassembly" if order else method
            result = run_scene(scene_text(args.packing, args.tile, args.kt, name, order),
                               ranks)
            row = {"packing": Path(args.packing).stem, "tile": args.tile, "ranks": ranks,
                   "kt_over_kn": args.kt, "method": method, "note": args.note, **result}
            if method == "global":
                exact = moduli(result)
            for predictor in ("stress", "energy"):
                k, g = moduli(result, predictor)
                if exact and exact[0] and k is not None:
                    row[f"err_K_{predictor}"] = (k - exact[0]) / exact[0]
                    row[f"err_G_{predictor}"] = (g - exact[1]) / exact[1]
            emit(args.json, row)


def cmd_pair(args):
    """A B A B ...: the sub-assembly-only scene against the global-only scene."""
    args.tile = tiling(args)
    a = scene_text(args.packing, args.tile, args.kt, "subassembly", args.order)
    b = scene_text(args.packing, args.tile, args.kt, "global")
    ratios, walls = [], {"subassembly": [], "global": []}
    for _ in range(args.warmup):
        run_scene(a, args.ranks), run_scene(b, args.ranks)
    for _ in range(args.repeat):
        ra, rb = run_scene(a, args.ranks), run_scene(b, args.ranks)
        walls["subassembly"].append(ra["wall_s"])
        walls["global"].append(rb["wall_s"])
        ratios.append(ra["wall_s"] / rb["wall_s"])
        last = (ra, rb)
    k_sub, g_sub = moduli(last[0])
    k_glob, g_glob = moduli(last[1])
    row = {"pair": f"m={args.order} vs global", "packing": Path(args.packing).stem,
           "tile": args.tile, "ranks": args.ranks, "kt_over_kn": args.kt,
           "particles": last[1].get("particles"), "nodes": last[1].get("nodes"),
           "ratio_median": statistics.median(ratios), "ratios": ratios,
           "subassembly_wall_s": walls["subassembly"], "global_wall_s": walls["global"],
           "subassembly_peak_rss_mb": last[0].get("peak_rss_mb"),
           "global_peak_rss_mb": last[1].get("peak_rss_mb"),
           "err_K": (k_sub - k_glob) / k_glob, "err_G": (g_sub - g_glob) / g_glob,
           "subassembly_phases": last[0]["timing"]["phases_s"],
           "global_phases": last[1]["timing"]["phases_s"], "note": args.note}
    emit(args.json, row)


def cmd_solvers(args):
    args.tile = tiling(args)
    reference = None
    for name, (options, ranks_ok) in SOLVERS.items():
        for ranks in args.ranks:
            if ranks not in ranks_ok or (args.only and name not in args.only):
                continue
            text = scene_text(args.packing, args.tile, args.kt, "global", options=options)
            result = run_scene(text, ranks, timeout=args.timeout)
            row = {"solver": name, "options": options, "packing": Path(args.packing).stem,
                   "tile": args.tile, "ranks": ranks, "kt_over_kn": args.kt,
                   "note": args.note, **result}
            recs = [r for r in result.get("records", []) if r["predictor"] == "stress"]
            if recs:
                rec = recs[0]
                row.update(iterations=rec["iterations"], residual_force=rec["residual_force"],
                           phases=result["timing"]["phases_s"], K=rec["K"], G=rec["G"])
                if reference is None:
                    reference = (rec["K"], rec["G"])
                row["dev_K"] = (rec["K"] - reference[0]) / reference[0]
                row["dev_G"] = (rec["G"] - reference[1]) / reference[1]
            emit(args.json, row)


def cmd_startup(args):
    """A 1,000-disk global-only scene on 2 ranks against the import floor, paired."""
    from granfem.packing.io import write_packing
    from granfem.packing.lattice import perturbed_lattice

    with tempfile.TemporaryDirectory(prefix="granfem-startup-") as tmp:
        tmp = Path(tmp)
        write_packing(tmp / "p.h5", perturbed_lattice(50, 20, seed=1))  # 1,000 disks
        scene = tmp / "scene.toml"
        scene.write_text(scene_text(tmp / "p.h5", 1, 0.5, "global"))
        scene_cmd = ["mpiexec", "-n", str(args.ranks), PYTHON, "-m", "granfem", str(scene),
                     "--fresh"]
        floor_cmd = ["mpiexec", "-n", str(args.ranks), PYTHON, "-c", FLOOR]
        ratios, a_walls, b_walls = [], [], []
        for k in range(args.repeat + 1):
            walls = []
            for cmd in (scene_cmd, floor_cmd):
                t0 = time.perf_counter()
                subprocess.run(cmd, cwd=tmp, env=ENV, capture_output=True, check=True)
                walls.append(time.perf_counter() - t0)
            if k:  # the first pair warms the caches
                a_walls.append(walls[0])
                b_walls.append(walls[1])
                ratios.append(walls[0] / walls[1])
        emit(args.json, {"startup": f"1,000 disks, global only, {args.ranks} ranks",
                         "scene_wall_s": a_walls, "floor_wall_s": b_walls,
                         "ratio_median": statistics.median(ratios), "ratios": ratios,
                         "note": args.note})


def load_rows(paths):
    rows = []
    for path in paths:
        for line in Path(path).read_text().splitlines():
            if line.strip():
                rows.append(json.loads(line))
    return rows


def label(method):
    return {"global": "global (MUMPS)", "mean_field": "mean field"}.get(
        method, f"m = {method[1:]}")


def error(row, name, predictor="stress"):
    value = row.get(f"err_{name}_{predictor}")
    return None if value is None else abs(value)


def cmd_plot(args):
    """Error against whole-process time (one panel per packing), time against N, and the
    summary tables (Markdown) from the JSON lines of ``trade``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in load_rows(args.files) if "method" in r and r.get("status") == "ok"]
    single = [r for r in rows if r["tile"] in (1, [1, 1]) and r["ranks"] == args.ranks]
    packings = sorted({r["packing"] for r in single})
    methods = METHODS[1:]
    colours = plt.get_cmap("tab10")
    fig, axes = plt.subplots(1, len(packings), figsize=(5.2 * len(packings), 4.6),
                             squeeze=False, sharey=True)
    for ax, packing in zip(axes[0], packings):
        mine = {r["method"]: r for r in single if r["packing"] == packing}
        for k, method in enumerate(methods):
            r = mine.get(method)
            if r is None:
                continue
            for name, marker in (("K", "o"), ("G", "s")):
                e = error(r, name)
                if e:
                    ax.loglog(r["wall_s"], e, marker, color=colours(k), ms=7,
                              label=f"{label(method)}" if name == "K" else None,
                              mfc="none" if name == "G" else colours(k))
        if "global" in mine:
            ax.axvline(mine["global"]["wall_s"], color="k", ls="--", lw=1)
            ax.text(mine["global"]["wall_s"], 0.98, "global solve ", rotation=90,
                    va="top", ha="right", fontsize=8, transform=ax.get_xaxis_transform())
        ax.set_title(packing.replace("packing_", "").replace("_N", ", N = "))
        ranks = f"{args.ranks} rank{'s' if args.ranks > 1 else ''}"
        ax.set_xlabel(f"whole-process wall time [s] ({ranks})")
        ax.grid(True, which="both", alpha=0.3)
    axes[0][0].set_ylabel("relative error against the global solve\n(filled: K, open: G)")
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="center right", fontsize=8)
    fig.tight_layout(rect=(0, 0, 0.88, 1))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=130)
    print(f"wrote {out}")
    if args.growth:
        growth_plot(rows, out.with_name(out.stem + "_growth.png"), plt, colours)
    print(summary_tables(rows, args.ranks))


def nodes_of(row):
    return row.get("particles") or 0


GROWTH_FROM = 150_000  # growth exponents from the large-N points (start-up dominates below)
METHODS = ["global", "mean_field"] + [f"m{k}" for k in range(1, 9)]


def growth_exponent(pts):
    """Slope of log t against log N over the points with N >= GROWTH_FROM (nan if < 2)."""
    big = [p for p in pts if p[0] >= GROWTH_FROM]
    if len(big) < 2:
        return float("nan")
    return np.polyfit(np.log([p[0] for p in big]), np.log([p[1] for p in big]), 1)[0]


def growth_plot(rows, path, plt, colours):
    """Whole-process time against N per method, G408 tilings, 2 ranks."""
    sel = [r for r in rows if r["packing"] == "packing_G408_N50000" and r["ranks"] == 2]
    fig, ax = plt.subplots(figsize=(7.5, 5.0))
    for k, method in enumerate(METHODS):
        pts = sorted((nodes_of(r), r["wall_s"]) for r in sel if r["method"] == method)
        if len(pts) < 2:
            continue
        n, t = np.array(pts, dtype=float).T
        ax.loglog(n, t, "o-" if method == "global" else "o--",
                  color="k" if method == "global" else colours(k - 1), lw=2 if k == 0 else 1,
                  label=f"{label(method)} (N^{growth_exponent(pts):.2f})")
    ax.set_xlabel("disks N (G408 tiled k x k)")
    ax.set_ylabel("whole-process wall time [s] (2 ranks)")
    ax.set_title(f"exponents fitted over N >= {GROWTH_FROM:,}", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    print(f"wrote {path}")


def summary_tables(rows, ranks):
    """Markdown: per packing (N = 50,000) the methods' time, memory and errors; then, from
    the G408 tilings, the growth exponents, the crossover N of each order against the
    global solve, the cheapest method for a target error at each N, and memory per disk."""
    out = []
    single = [r for r in rows if r["tile"] in (1, [1, 1]) and r["ranks"] == ranks]
    for packing in sorted({r["packing"] for r in single}):
        out += [f"\n**{packing}**, {ranks} ranks, whole process:\n",
                "| method | wall s | peak MB per rank | err K stress | err G stress | "
                "err K energy | err G energy |", "|---|---|---|---|---|---|---|"]
        for r in sorted((r for r in single if r["packing"] == packing),
                        key=lambda r: (r["method"] != "global", r["method"])):
            errs = " | ".join(f"{100 * error(r, n, p):.2f} %" if error(r, n, p) is not None
                              else "" for p in ("stress", "energy") for n in ("K", "G"))
            out.append(f"| {label(r['method'])} | {r['wall_s']:.2f} | "
                       f"{r.get('peak_rss_mb') or 0:.0f} | {errs} |")
    growth = [r for r in rows if r["packing"] == "packing_G408_N50000" and r["ranks"] == ranks]
    by = {}
    for r in growth:
        by.setdefault(r["method"], {})[nodes_of(r)] = r
    if "global" not in by or len(by["global"]) < 2:
        return "\n".join(out)
    sizes = sorted(by["global"])
    out += [f"\n**G408 tiled ({ranks} rank{'s' if ranks > 1 else ''}): whole-process seconds "
            f"by N, growth exponent (fit over N >= {GROWTH_FROM:,}), crossover against the "
            f"global solve**\n",
            "| method | " + " | ".join(f"N = {n:,}" for n in sizes) +
            " | exponent | faster than global at every N from | "
            "peak MB per rank per 1000 disks (largest N) |",
            "|---|" + "---|" * (len(sizes) + 3)]
    for method in METHODS:
        if method not in by:
            continue
        pts = [(n, by[method][n]["wall_s"]) for n in sizes if n in by[method]]
        slope = growth_exponent(pts)
        faster = [t < by["global"][n]["wall_s"] for n, t in pts]
        cross = next((pts[k][0] for k in range(len(pts)) if all(faster[k:])), None)
        biggest = by[method][pts[-1][0]]
        cells = " | ".join(f"{by[method][n]['wall_s']:.1f}" if n in by[method] else ""
                           for n in sizes)
        if method == "global" or len(pts) < len(sizes):
            crossing = "-"  # not measured at every N
        else:
            crossing = f"{cross:,}" if cross else "never"
        out.append(f"| {label(method)} | {cells} | {slope:.2f} | {crossing} | "
                   f"{1000 * (biggest.get('peak_rss_mb') or 0) / pts[-1][0]:.1f} |")
    errors = {r["method"]: r for r in single if r["packing"] == "packing_G408_N50000"}
    out += ["\n**Cheapest method for a target error (stress-based; errors of the untiled "
            f"G408, which tiling keeps), {ranks} rank{'s' if ranks > 1 else ''}**\n",
            "| N | target | K: method, s | G: method, s |", "|---|---|---|---|"]
    for n in sizes:
        for target in (0.01, 0.02, 0.05, 0.10):
            cells = []
            for name in ("K", "G"):
                best = None
                for method, rec in by.items():
                    if n not in rec:
                        continue
                    e = 0.0 if method == "global" else error(errors.get(method, {}), name)
                    if e is not None and e <= target and (best is None or
                                                          rec[n]["wall_s"] < best[1]):
                        best = (method, rec[n]["wall_s"])
                cells.append(f"{label(best[0])}, {best[1]:.1f}" if best else "")
            out.append(f"| {n:,} | {100 * target:.0f} % | {cells[0]} | {cells[1]} |")
    return "\n".join(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)
    plot = sub.add_parser("plot")
    plot.add_argument("files", nargs="+")
    plot.add_argument("--out", default=str(ROOT / "docs" / "trade.png"))
    plot.add_argument("--ranks", type=int, default=2)
    plot.add_argument("--growth", action="store_true", help="also the time-against-N plot")
    for name in ("trade", "pair", "solvers", "startup"):
        p = sub.add_parser(name)
        p.add_argument("--json", help="append JSON lines here")
        p.add_argument("--note", default="", help="what else ran on the machine")
        if name != "startup":
            p.add_argument("--packing", default=str(ROOT / "inputs" / "packing_G408_N50000.h5"))
            p.add_argument("--tile", type=int, nargs="+", default=[1],
                           help="k (k x k copies) or kx ky")
            p.add_argument("--kt", type=float, default=0.5)
    trade, pair, solvers, startup = (sub.choices[n] for n in ("trade", "pair", "solvers",
                                                              "startup"))
    trade.add_argument("--ranks", type=int, nargs="+", default=[2])
    trade.add_argument("--orders", type=int, nargs="+", default=list(range(1, 9)))
    pair.add_argument("--order", type=int, default=2)
    pair.add_argument("--ranks", type=int, default=2)
    pair.add_argument("--repeat", type=int, default=3)
    pair.add_argument("--warmup", type=int, default=1)
    solvers.add_argument("--ranks", type=int, nargs="+", default=[1, 2])
    solvers.add_argument("--timeout", type=float, default=900.0)
    solvers.add_argument("--only", nargs="*", help="solver names (default: all)")
    startup.add_argument("--ranks", type=int, default=2)
    startup.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args(argv)
    {"trade": cmd_trade, "pair": cmd_pair, "solvers": cmd_solvers, "startup": cmd_startup,
     "plot": cmd_plot}[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
