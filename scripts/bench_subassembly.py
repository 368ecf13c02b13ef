"""Benchmark of the sub-assembly method (issue 4): speed for accuracy, 1 vs 2 ranks, growth.

    # table: wall time and relative error vs the global solve, per kt/kn and order
    mpiexec -n 2 python scripts/bench_subassembly.py run --packing inputs/packing_G408_N2000.h5 \
        --tile 5 --kt 1e-4 1e-2 0.1 0.5 1 --orders 1 2 3 4 5 6
    # growth with N (tile k x k), one kt/kn, one order
    mpiexec -n 2 python scripts/bench_subassembly.py growth --tiles 1 2 3 4 5 --order 4
    # 1 rank vs 2 ranks within one run (same machine load for both)
    OMPI_MCA_mpi_yield_when_idle=1 mpiexec -n 2 python scripts/bench_subassembly.py scaling \
        --kt 0.5 --orders 2 4 6
    # Section 5.4: unfiltered + pseudo-inverse vs filtered
    python scripts/bench_subassembly.py filtering --packing inputs/packing_G353_N2000.h5
    # error-versus-time plot from the JSON files written by ``run``
    python scripts/bench_subassembly.py plot scripts/results/subassembly_*.json --out plot.png
    # the dense-kernel comparison behind the design choice (serial)
    python scripts/bench_subassembly.py kernels

Times are wall seconds, max over ranks; ``wall_s`` of an order is predict()'s own time
(index sets, extraction, solves; both loadings), without the moduli evaluation and the
diagnostics. The global time is matrix assembly + MUMPS factorisation + both solves.
The machine is shared: compare ratios measured within one run.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
from mpi4py import MPI
from petsc4py import PETSc

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))

from granfem.model.network import build_network  # noqa: E402
from granfem.moduli import evaluate  # noqa: E402
from granfem.packing.io import read_packing  # noqa: E402
from granfem.packing.tiling import tile  # noqa: E402
from granfem.solvers.global_solve import solve_global  # noqa: E402
from granfem.solvers.subassembly import predict  # noqa: E402
from granfem.solvers.system import ContactLaw, GlobalSystem  # noqa: E402

COMM = MPI.COMM_WORLD


def say(*args):
    PETSc.Sys.Print(" ".join(str(a) for a in args))
    sys.stdout.flush()


def network_of(path: str, k: int):
    packing = read_packing(path)
    return build_network(tile(packing, k) if k > 1 else packing), packing.n_particles * k * k


def timed_global(system):
    COMM.Barrier()
    t = time.perf_counter()
    system.matrix  # lazily assembled
    solution = solve_global(system, loadings=("K", "G"))
    wall = COMM.allreduce(time.perf_counter() - t, op=MPI.MAX)
    return solution, wall


def rel(a, b):
    return float(abs(a / b - 1.0))


def warm_up():
    """Load the cached numba kernels once (a per-process cost, not an order's)."""
    from granfem.packing.lattice import perturbed_lattice
    from granfem.solvers.subassembly import load_kernels

    say(f"# numba kernels loaded in {load_kernels():.2f} s")

    system = GlobalSystem(build_network(perturbed_lattice(4, 4, seed=0)), ContactLaw(1.0, 0.5),
                          COMM)
    predict(system, 2, singular="filter")
    predict(system, 2, singular="pinv")
    system.destroy()


def run(args):
    warm_up()
    network, n_disks = network_of(args.packing, args.tile)
    say(f"# {args.packing} tiled {args.tile}x{args.tile}: {n_disks} disks, {network.n_nodes} "
        f"nodes, Gamma = {network.coordination:.3f}, ranks = {COMM.Get_size()}")
    rows = []
    for kt in args.kt:
        system = GlobalSystem(network, ContactLaw(1.0, kt), COMM)
        solution, g_wall = timed_global(system)
        exact = evaluate(system, solution.fields).stress_based
        rows.append({"kt_over_kn": kt, "method": "global", "order": None, "wall_s": g_wall,
                     "K": exact.K, "G": exact.G})
        say(f"kt/kn={kt:g} global: {g_wall:.3f} s  K={exact.K:.6g} G={exact.G:.6g}")
        COMM.Barrier()
        t = time.perf_counter()
        affine = evaluate(system, {"K": None, "G": None})  # uniform strain, actual contacts
        mf_wall = COMM.allreduce(time.perf_counter() - t, op=MPI.MAX)
        s, e = affine.stress_based, affine.energy_based
        rows.append({"kt_over_kn": kt, "method": "mean_field", "order": None, "wall_s": mf_wall,
                     "N_avg": 0.0, "err_K_stress": rel(s.K, exact.K),
                     "err_G_stress": rel(s.G, exact.G), "err_K_energy": rel(e.K, exact.K),
                     "err_G_energy": rel(e.G, exact.G)})
        say(f"  mean field: {mf_wall:.3f} s err K {rel(s.K, exact.K):.2%} "
            f"G {rel(s.G, exact.G):.2%}")
        for order in args.orders:
            COMM.Barrier()
            pred = predict(system, order, stiffness=args.stiffness, singular=args.singular,
                           diagnostics=False)
            response = evaluate(system, pred.fields)
            s, e = response.stress_based, response.energy_based
            row = {"kt_over_kn": kt, "method": "subassembly", "order": order,
                   "wall_s": pred.wall_s, "N_avg": pred.diagnostics["N_avg"],
                   "timing": pred.diagnostics["timing"],
                   "K_stress": s.K, "G_stress": s.G, "K_energy": e.K, "G_energy": e.G,
                   "err_K_stress": rel(s.K, exact.K), "err_G_stress": rel(s.G, exact.G),
                   "err_K_energy": rel(e.K, exact.K), "err_G_energy": rel(e.G, exact.G),
                   "patches": pred.diagnostics["patches"]}
            rows.append(row)
            say(f"  m={order} N_avg={row['N_avg']:.1f} wall {pred.wall_s:.3f} s "
                f"(cpu {row['timing']['cpu_s']:.3f}; sets {row['timing']['index_sets_s']:.3f}, extract "
                f"{row['timing']['extraction_s']:.3f}, solve {row['timing']['solve_s']:.3f}) "
                f"err stress K {row['err_K_stress']:.2%} G {row['err_G_stress']:.2%} | "
                f"energy K {row['err_K_energy']:.2%} G {row['err_G_energy']:.2%}")
            for vec in pred.fields.values():
                vec.destroy()
        for vec in solution.fields.values():
            vec.destroy()
        system.destroy()
    out = Path(args.out_dir)
    if COMM.Get_rank() == 0:
        out.mkdir(parents=True, exist_ok=True)
        name = out / f"subassembly_{Path(args.packing).stem}_t{args.tile}_np{COMM.Get_size()}{args.tag}.json"
        import hashlib

        meta = {"packing": args.packing,
                "packing_md5": hashlib.md5(Path(args.packing).read_bytes()).hexdigest(),
                "tile": args.tile, "disks": n_disks,
                "nodes": network.n_nodes, "coordination": network.coordination,
                "ranks": COMM.Get_size(), "stiffness": args.stiffness,
                "singular": args.singular, "host": platform.node(),
                "date": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())}
        name.write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))
        say(f"# wrote {name}")
        say(table(rows, COMM.Get_size()))


def table(rows, ranks):
    lines = [f"| kt/kn | method | m | N_avg | wall s ({ranks} rk) | err K stress | err G stress "
             "| err K energy | err G energy |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r["method"] == "global":
            lines.append(f"| {r['kt_over_kn']:g} | global | | | {r['wall_s']:.3f} | 0 | 0 | 0 | 0 |")
        else:
            lines.append(f"| {r['kt_over_kn']:g} | {r['method']} | {r['order'] or ''} | "
                         f"{r['N_avg']:.1f} "
                         f"| {r['wall_s']:.3f} | {r['err_K_stress']:.2%} | {r['err_G_stress']:.2%}"
                         f" | {r['err_K_energy']:.2%} | {r['err_G_energy']:.2%} |")
    return "\n".join(lines)


def growth(args):
    warm_up()
    say(f"# growth with N: {args.packing}, kt/kn = {args.kt[0]}, order {args.order}, "
        f"ranks = {COMM.Get_size()}")
    say("| tile | disks | nodes | subassembly wall s | cpu s (max rank) | wall s per 1000 nodes "
        "| global wall s |")
    say("|---|---|---|---|---|---|---|")
    for k in args.tiles:
        network, n_disks = network_of(args.packing, k)
        system = GlobalSystem(network, ContactLaw(1.0, args.kt[0]), COMM)
        solution, g_wall = timed_global(system) if not args.no_global else (None, float("nan"))
        COMM.Barrier()
        pred = predict(system, args.order, diagnostics=False)
        say(f"| {k} | {n_disks} | {network.n_nodes} | {pred.wall_s:.3f} | "
            f"{pred.diagnostics['timing']['cpu_s']:.3f} | "
            f"{1000 * pred.wall_s / network.n_nodes:.4f} | {g_wall:.3f} |")
        system.destroy()


def scaling(args):
    """1 rank vs all ranks within ONE mpiexec run, alternating, so that both see the same
    machine load: predict() on COMM_WORLD, then on COMM_SELF on rank 0 while the other
    ranks wait (run with OMPI_MCA_mpi_yield_when_idle=1 so that they do not spin)."""
    warm_up()
    network, n_disks = network_of(args.packing, args.tile)
    law = ContactLaw(1.0, args.kt[0])
    world = GlobalSystem(network, law, COMM)
    world.matrix
    single = GlobalSystem(network, law, MPI.COMM_SELF) if COMM.Get_rank() == 0 else None
    if single is not None:
        single.matrix
    say(f"# scaling: {n_disks} disks, {network.n_nodes} nodes, kt/kn = {args.kt[0]}, "
        f"{COMM.Get_size()} ranks vs 1, alternating, {args.repeat} repeats")
    say("| m | wall 1 rank | wall all ranks | wall ratio | cpu 1 rank | cpu max rank | "
        "cpu ratio |")
    say("|---|---|---|---|---|---|---|")
    for order in args.orders:
        one, many = [], []
        for _ in range(args.repeat):
            COMM.Barrier()
            p = predict(world, order, diagnostics=False)
            many.append((p.wall_s, p.diagnostics["timing"]["cpu_s"]))
            COMM.Barrier()
            if single is not None:
                p = predict(single, order, diagnostics=False)
                one.append((p.wall_s, p.diagnostics["timing"]["cpu_s"]))
            COMM.Barrier()
        if COMM.Get_rank() == 0:
            w1, c1 = np.median(one, axis=0)
            wn, cn = np.median(many, axis=0)
            say(f"| {order} | {w1:.3f} | {wn:.3f} | {w1 / wn:.2f} | {c1:.3f} | {cn:.3f} | "
                f"{c1 / cn:.2f} |")
        COMM.Barrier()


def filtering(args):
    """Section 5.4: all contacts + pseudo-inverse against the filtered network (Section 4)."""
    warm_up()
    packing = read_packing(args.packing)
    nets = {"filtered": build_network(packing, filtering=True),
            "unfiltered": build_network(packing, filtering=False)}
    say(f"# {args.packing}: filtered {nets['filtered'].n_contacts} contacts / "
        f"{nets['filtered'].n_nodes} particles, unfiltered {nets['unfiltered'].n_contacts} / "
        f"{nets['unfiltered'].n_nodes}; pinv rcond = {args.rcond:g}")
    say("| kt/kn | m | dK stress | dG stress | dK energy | dG energy | discarded modes |")
    say("|---|---|---|---|---|---|---|")
    for kt in args.kt:
        systems = {k: GlobalSystem(v, ContactLaw(1.0, kt), COMM) for k, v in nets.items()}
        exact = {k: evaluate(s, solve_global(s, loadings=("K", "G")).fields).stress_based
                 for k, s in systems.items()}
        say(f"| {kt:g} | exact | {exact['unfiltered'].K / exact['filtered'].K - 1:+.3%} | "
            f"{exact['unfiltered'].G / exact['filtered'].G - 1:+.3%} | | | |")
        for order in args.orders:
            a = evaluate(systems["filtered"], predict(systems["filtered"], order,
                                                      diagnostics=False).fields)
            pu = predict(systems["unfiltered"], order, singular="pinv", rcond=args.rcond,
                         diagnostics=False)
            b = evaluate(systems["unfiltered"], pu.fields)
            say(f"| {kt:g} | {order} | {b.stress_based.K / a.stress_based.K - 1:+.3%} | "
                f"{b.stress_based.G / a.stress_based.G - 1:+.3%} | "
                f"{b.energy_based.K / a.energy_based.K - 1:+.3%} | "
                f"{b.energy_based.G / a.energy_based.G - 1:+.3%} | "
                f"{pu.diagnostics['patches']['discarded_modes']} |")
        for s in systems.values():
            s.destroy()


def plot(args):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5), sharey=True)
    for path in args.files:
        data = json.loads(Path(path).read_text())
        ranks = data["meta"]["ranks"]
        name = Path(data["meta"]["packing"]).stem.replace("packing_", "")
        rows = data["rows"]
        for kt in sorted({r["kt_over_kn"] for r in rows}):
            # the mean field (order 0 on the plot) then the orders m = 1, 2, ...
            sub = [r for r in rows if r["kt_over_kn"] == kt
                   and r["method"] in ("mean_field", "subassembly")]
            glob = [r for r in rows if r["kt_over_kn"] == kt and r["method"] == "global"]
            for ax, pred in zip(axes, ("stress", "energy")):
                t = [r["wall_s"] for r in sub]
                err = [max(r[f"err_K_{pred}"], r[f"err_G_{pred}"]) for r in sub]
                line, = ax.loglog(t, err, "o-" if ranks == 2 else "s--",
                                  label=f"{name} kt/kn={kt:g}, {ranks} rk")
                for r, x, y in zip(sub, t, err):
                    ax.annotate(str(r["order"] or 0), (x, y), fontsize=7)
                if glob:
                    ax.axvline(glob[0]["wall_s"], color=line.get_color(), lw=0.6, ls=":")
    for ax, pred in zip(axes, ("stress", "energy")):
        ax.set_xlabel("wall time [s] (dotted: global solve)")
        ax.set_title(f"{pred}-based prediction (labels: order m, 0 = mean field)")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("max(|K/K_exact - 1|, |G/G_exact - 1|)")
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=120)
    print(f"wrote {args.out}")


def kernels(args):
    """Dense SPD solves of patch-like size: the kernel used vs numpy's stacked solvers."""
    from granfem.solvers import subassembly as sa
    from granfem.solvers.threads import blas_threads

    rng = np.random.default_rng(0)
    print("| n (DOFs) | kernel dpotrf+sweeps us | numpy stacked solve us | numpy stacked "
          "cholesky us | numpy stacked eigvalsh us |")
    print("|---|---|---|---|---|")
    with blas_threads(1):
        for n in args.sizes:
            k = n // 3
            batch = max(50, int(3e7 / n**3))
            m = rng.standard_normal((batch, n, n))
            a = m @ np.swapaxes(m, 1, 2) + n * np.eye(n)
            b = rng.standard_normal((batch, 2, n))
            # the kernel on block-diagonal CSR holding the batch: one patch per block
            import scipy.sparse as sp

            csr = sp.block_diag(list(a), format="csr")
            rhs = b.transpose(1, 0, 2).reshape(2, -1)
            ptr = np.arange(batch + 1, dtype=np.int64) * k
            nodes = np.arange(batch * k, dtype=np.int64)
            out = np.zeros((batch, 2, 3))
            zeros = np.zeros(batch, dtype=np.int64)
            args_k = (ptr, nodes, np.zeros(batch * k, dtype=np.int64), np.ones(batch, dtype=np.int64), 3, csr.indptr.astype(np.int64),
                      csr.indices.astype(np.int64), csr.data, rhs, 0, 1e-10, out, zeros.copy(),
                      zeros.copy(), np.zeros(batch), np.zeros(batch), 0)
            sa._solve_patches(*args_k)
            t = time.perf_counter()
            sa._solve_patches(*args_k)
            tk = (time.perf_counter() - t) / batch
            t = time.perf_counter()
            x = np.linalg.solve(a, np.swapaxes(b, 1, 2))
            ts = (time.perf_counter() - t) / batch
            t = time.perf_counter()
            np.linalg.cholesky(a)
            tc = (time.perf_counter() - t) / batch
            t = time.perf_counter()
            np.linalg.eigvalsh(a)
            te = (time.perf_counter() - t) / batch
            # the kernel returns the centre = first node of each block
            assert np.allclose(out[:, :, :], np.swapaxes(x, 1, 2)[:, :, :3])
            print(f"| {n} | {tk * 1e6:.1f} | {ts * 1e6:.1f} | {tc * 1e6:.1f} | {te * 1e6:.1f} |")


def main():
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--packing", default=str(ROOT / "inputs/packing_G408_N2000.h5"))
    common.add_argument("--kt", type=float, nargs="+", default=[1e-4, 1e-2, 0.1, 0.5, 1.0])
    p = sub.add_parser("run", parents=[common])
    p.add_argument("--tile", type=int, default=5)
    p.add_argument("--orders", type=int, nargs="+", default=list(range(1, 9)))
    p.add_argument("--stiffness", default="local")
    p.add_argument("--singular", default="filter")
    p.add_argument("--out-dir", default=str(HERE / "results"))
    p.add_argument("--tag", default="", help="suffix of the JSON file name")
    p = sub.add_parser("growth", parents=[common])
    p.add_argument("--tiles", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    p.add_argument("--order", type=int, default=4)
    p.add_argument("--no-global", action="store_true")
    p = sub.add_parser("scaling", parents=[common])
    p.add_argument("--tile", type=int, default=5)
    p.add_argument("--orders", type=int, nargs="+", default=[2, 4, 6])
    p.add_argument("--repeat", type=int, default=3)
    p = sub.add_parser("filtering", parents=[common])
    p.add_argument("--orders", type=int, nargs="+", default=[1, 2, 3, 4])
    p.add_argument("--rcond", type=float, default=1e-10)
    p = sub.add_parser("plot")
    p.add_argument("files", nargs="+")
    p.add_argument("--out", default=str(HERE / "results/subassembly_error_vs_time.png"))
    p = sub.add_parser("kernels")
    p.add_argument("--sizes", type=int, nargs="+", default=[15, 45, 90, 225, 435])
    args = parser.parse_args()
    {"run": run, "growth": growth, "scaling": scaling, "filtering": filtering,
     "plot": plot, "kernels": kernels}[args.command](args)


if __name__ == "__main__":
    main()
