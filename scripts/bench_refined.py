"""The refined method (issue 23) against the global solve: iterations and time to G within
given relative errors, whole processes paired with /work/shared/tools/pairtime.py.

    python scripts/bench_refined.py --packing inputs/packing_G408_N50000.h5 --ranks 2 \
        --orders 2 3 --errors 1e-2 1e-4 --pairs 3 --json scripts/results/refined_G408_N50000.jsonl

1. **Convergence** (one run per order, every iterate recorded, the global solve beside it):
   for each error e, the first CG iterate (symmetric variant) whose energy-based G (an
   upper bound) and whose stress-based G are within e of the global solve's, the solver
   seconds to reach it (set-up included: the iterates' ``time_s``) and the iterate where the
   delay-d estimate first says e (``refined_target``). The run stops where the estimate
   says 1/100 of the smallest error (CONVERGENCE_MARGIN).
2. **Whole process**, paired A B A B against the global-only scene (``python -m granfem
   SCENE --fresh`` under ``mpiexec -n R``): the refined-only scene (a) stopped by its own
   estimate (``refined_target = e``, what a user runs: the error it reached is reported)
   and (b) told the iteration count step 1 found (``refined_max_iterations``, the cheapest
   it could be), both without the per-iterate moduli (``refined_history = false``).

3. With ``--estimate PACKING ...`` instead: the estimate's reliability, in one process per
   call, no timing: for each packing and ``--kts`` ratio, CG (m = the first of
   ``--orders``, d = 10) to a relative residual of 1e-12 (at most 5,000 steps) and, over
   the iterates with a complete estimate and a true relative energy error above 1e-10, the
   ratio true / estimated error (min, median, max; ``below``: how many overestimated):

       python scripts/bench_refined.py --estimate inputs/packing_G*_N2000.h5 \
           --kts 1e-4 1e-2 1 --orders 2 --json scripts/results/refined_estimate_N2000.jsonl

Scenes and results go to ``--work``; one JSON line per measurement to ``--json``. On a
shared machine say what else ran (the log prints the load before each pair).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
PAIRTIME = Path("/work/shared/tools/pairtime.py")
MPI_ENV = {"OMPI_ALLOW_RUN_AS_ROOT": "1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1",
           "OMPI_MCA_rmaps_base_oversubscribe": "1",
           "OMPI_MCA_btl_vader_single_copy_mechanism": "none"}

# step 1 stops where the estimate says this fraction of the smallest error asked (the
# estimate underestimates by up to ~10x at kt/kn = 0.5 on G408 N2000: docs/refined.md)
CONVERGENCE_MARGIN = 1e-2

SCENE = """[packing]
file = "{packing}"
[contact]
kt_over_kn = [{kt}]
[analysis]
methods = {methods}
quantities = ["G"]
refined_orders = [{order}]
refined_variants = ["symmetric"]
refined_rtol = {rtol}
refined_target = {target}
refined_max_iterations = {max_iterations}
refined_delay = {delay}
refined_history = {history}
[output]
dir = "{out}"
"""


def scene(work: Path, name: str, **values) -> Path:
    defaults = dict(methods='["refined"]', rtol=1e-12, target=0.0, max_iterations=5000,
                    delay=10, history="false", order=2)
    path = work / f"{name}.toml"
    path.write_text(SCENE.format(**{**defaults, **values, "out": work / name}))
    return path


def command(args, path: Path) -> str:
    python = sys.executable
    prefix = f"mpiexec -n {args.ranks} " if args.ranks > 1 else ""
    return f"{prefix}{python} -m granfem {path} --fresh"


def run(args, path: Path) -> list[dict]:
    env = {**os.environ, **MPI_ENV}
    subprocess.run(command(args, path), shell=True, check=True, env=env, cwd=ROOT,
                   stdout=subprocess.DEVNULL)
    return json.loads((path.parent / path.stem / "results.json").read_text())["records"]


def convergence(args, order: int) -> dict:
    """Step 1: the iterates of one order against the global solve."""
    path = scene(args.work, f"convergence_m{order}", packing=args.packing, kt=args.kt,
                 methods='["global", "refined"]', order=order, history="true",
                 max_iterations=args.max_iterations, target=min(args.errors) * CONVERGENCE_MARGIN)
    records = run(args, path)
    exact = next(r for r in records if r["method"] == "global" and r["predictor"] == "energy")
    row = next(r for r in records if r["method"] == "refined" and r["predictor"] == "energy")
    iterates = row["iterates"]["G"]
    g = exact["G"]
    out = {"order": order, "exact_G": g, "global_wall_s": exact["wall_s"], "errors": {}}
    for e in args.errors:
        found = {}
        for predictor in ("energy_based", "stress_based"):
            hit = next((it for it in iterates if abs(it[predictor] / g - 1) <= e), None)
            found[predictor] = None if hit is None else {"iteration": hit["iteration"],
                                                        "solver_s": hit["time_s"]}
        said = next((it["iteration"] for it in iterates
                     if it.get("estimate_terms") == 10 and it["estimate_energy"] <= e), None)
        found["estimate_says"] = said
        out["errors"][str(e)] = found
    out["iterate_0_error"] = iterates[0]["energy_based"] / g - 1
    return out


def pair(args, a: Path, b: Path) -> dict:
    """pairtime's medians of two whole processes, A/B pair by pair."""
    load = os.getloadavg()
    text = subprocess.run([sys.executable, str(PAIRTIME), "-n", str(args.pairs), "--warmup",
                           "1", "--", command(args, a), command(args, b)],
                          env={**os.environ, **MPI_ENV}, cwd=ROOT, capture_output=True,
                          text=True, check=True).stdout
    print(f"  load before: {load[0]:.2f}\n" + "\n".join("  " + line for line in
                                                        text.strip().splitlines()), flush=True)
    medians = [float(x) for x in re.findall(r"median ([0-9.]+)", text)]
    return {"a_s": medians[0], "b_s": medians[1], "ratio": medians[2],
            "load_before": load[0]}


def estimate_reliability(packings, kts, order: int, delay: int = 10) -> list[dict]:
    """Step 3: true / estimated relative energy error of every CG iterate (see above)."""
    import numpy as np

    sys.path.insert(0, str(ROOT))
    from granfem.methods.refined import relative_estimates
    from granfem.model.network import build_network
    from granfem.moduli import evaluate
    from granfem.packing.io import read_packing
    from granfem.solvers import schwarz
    from granfem.solvers.assembly import ContactLaw
    from granfem.solvers.global_solve import solve_global
    from granfem.solvers.petsc import GlobalSystem

    lines = []
    for path in packings:
        network = build_network(read_packing(path))
        for kt in kts:
            system = GlobalSystem(network, ContactLaw(1.0, kt))
            exact = evaluate(system, solve_global(system, loadings=("K", "G")).fields)
            matrix, pinned = system.pinned_matrix(0)
            operator = schwarz.SchwarzOperator(system, order, "symmetric", matrix, pinned)
            out = {"kind": "estimate", "packing": Path(path).name, "kt": kt, "order": order,
                   "delay": delay}
            for name in ("K", "G"):
                load, x0 = schwarz.pinned_start(system, operator, pinned,
                                                network.dim.loadings[name])
                mean_field = 2 * network.area * evaluate(system, {name: None}).energy[name]
                result = schwarz.conjugate_gradients(matrix, operator, load, x0, mean_field,
                                                     rtol=1e-12, target=0.0,
                                                     max_iterations=5000, delay=delay)
                load.destroy()
                truth = 2 * network.area * exact.energy[name]
                true = np.array([(it.energy - truth) / truth for it in result.iterates])
                rows = relative_estimates(result, delay, mean_field)
                estimate = np.array([r["energy"] for r in rows])
                judged = np.array([r["terms"] == delay for r in rows]) & (true > 1e-10)
                ratio = true[judged] / estimate[judged]
                out[name] = {"iterations": len(result.iterates) - 1,
                             "converged": result.converged, "min": float(ratio.min()),
                             "median": float(np.median(ratio)), "max": float(ratio.max()),
                             "below": int((ratio < 1 - 1e-6).sum())}
            print(json.dumps(out), flush=True)
            lines.append(out)
            operator.destroy()
            matrix.destroy()
            system.destroy()
    return lines


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--packing", default=str(ROOT / "inputs" / "packing_G408_N50000.h5"))
    parser.add_argument("--kt", type=float, default=0.5)
    parser.add_argument("--orders", type=int, nargs="+", default=[2, 3])
    parser.add_argument("--errors", type=float, nargs="+", default=[1e-2, 1e-4])
    parser.add_argument("--ranks", type=int, default=2)
    parser.add_argument("--pairs", type=int, default=3)
    parser.add_argument("--max-iterations", type=int, default=3000)
    parser.add_argument("--work", type=Path, default=Path("/tmp/bench_refined"))
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--estimate", nargs="+", default=None, metavar="PACKING",
                        help="step 3 only: the estimate's reliability on these packings")
    parser.add_argument("--kts", type=float, nargs="+", default=[1e-4, 1e-2, 1.0])
    parser.add_argument("--skip-timing", action="store_true",
                        help="step 1 only (no paired whole-process runs)")
    args = parser.parse_args(argv)
    args.packing = str(Path(args.packing).resolve())
    args.work.mkdir(parents=True, exist_ok=True)
    if args.estimate:
        write_lines(args.json, estimate_reliability(args.estimate, args.kts, args.orders[0]))
        return
    lines = []
    global_scene = scene(args.work, "global", packing=args.packing, kt=args.kt,
                         methods='["global"]')
    for order in args.orders:
        found = convergence(args, order)
        print(f"m = {order}: iterate 0 (the prediction) energy-based G error "
              f"{found['iterate_0_error']:.3g}", flush=True)
        for e, hit in found["errors"].items():
            print(f"  G within {e}: energy-based {hit['energy_based']}, stress-based "
                  f"{hit['stress_based']}, the estimate says {e} at {hit['estimate_says']}",
                  flush=True)
        lines.append({"kind": "convergence", "packing": args.packing, "kt": args.kt,
                      "ranks": args.ranks, **found})
        if args.skip_timing:
            continue
        for e, hit in found["errors"].items():
            if hit["energy_based"] is None:
                continue
            n = hit["energy_based"]["iteration"]
            routes = {"target": dict(target=float(e), max_iterations=args.max_iterations),
                      "told": dict(max_iterations=n + 10, rtol=1e-300)}
            for route, values in routes.items():
                path = scene(args.work, f"{route}_m{order}_e{e}", packing=args.packing,
                             kt=args.kt, order=order, **values)
                print(f"m = {order}, G within {e}, route {route} ({values}) against global:")
                timing = pair(args, path, global_scene)
                rec = next(r for r in run(args, path) if r["predictor"] == "energy")
                reached = rec["G"] / found["exact_G"] - 1
                print(f"  reported iterate {rec['reported_iteration']}, energy-based G error "
                      f"{reached:.3g}, estimate {rec['estimate_G']:.3g}", flush=True)
                lines.append({"kind": "pair", "packing": args.packing, "kt": args.kt,
                              "ranks": args.ranks, "order": order, "error": float(e),
                              "route": route, "reported_iteration": rec["reported_iteration"],
                              "reached_error": reached, "estimate": rec["estimate_G"],
                              **timing})
    write_lines(args.json, lines)


def write_lines(path, lines):
    if path:
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("a") as f:
            for line in lines:
                f.write(json.dumps(line) + "\n")


if __name__ == "__main__":
    main()
