"""In-process measurements behind the sub-assembly method's design choices.

The trade a user meets (whole processes, error against time) is scripts/bench_trade.py;
this script times one phase inside one process:

    # 1 rank vs 2 ranks within one run (same machine load for both)
    OMPI_MCA_mpi_yield_when_idle=1 mpiexec -n 2 python scripts/bench_subassembly.py scaling \
        --packing inputs/packing_G353_N50000.h5 --tile 1 --kt 0.5 --orders 2 4 6
    # Section 5.4: unfiltered + pseudo-inverse against filtered
    python scripts/bench_subassembly.py filtering --packing inputs/packing_G353_N2000.h5
    # the dense-kernel comparison behind RING_MIN and the kernels (serial)
    python scripts/bench_subassembly.py kernels

Times are wall seconds, max over ranks, of predict() (index sets, extraction, solves,
report; both loadings). The machine is shared: compare ratios measured within one run.
"""

from __future__ import annotations

import argparse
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
from granfem.solvers.assembly import ContactLaw  # noqa: E402
from granfem.solvers.global_solve import solve_global  # noqa: E402
from granfem.solvers.petsc import GlobalSystem  # noqa: E402
from granfem.solvers.subassembly import predict  # noqa: E402

COMM = MPI.COMM_WORLD


def say(*args):
    PETSc.Sys.Print(" ".join(str(a) for a in args))
    sys.stdout.flush()


def network_of(path: str, k: int):
    packing = read_packing(path)
    return build_network(tile(packing, k) if k > 1 else packing), packing.n_particles * k * k


def rel(a, b):
    return float(abs(a / b - 1.0))


def warm_up():
    """Load the cached numba kernels once (a per-process cost, not an order's)."""
    from granfem.packing.lattice import perturbed_lattice
    from granfem.solvers.patches import load_kernels

    say(f"# numba kernels loaded in {load_kernels():.2f} s")

    system = GlobalSystem(build_network(perturbed_lattice(4, 4, seed=0)), ContactLaw(1.0, 0.5),
                          COMM)
    predict(system, 2, singular="filter")
    predict(system, 2, singular="pinv")
    system.destroy()


def scaling(args):
    """1 rank vs all ranks within ONE mpiexec run, alternating, so that both see the same
    machine load: predict() on COMM_WORLD, then on COMM_SELF on rank 0 while the other
    ranks wait (run with OMPI_MCA_mpi_yield_when_idle=1 so that they do not spin)."""
    warm_up()
    network, n_disks = network_of(args.packing, args.tile)
    law = ContactLaw(1.0, args.kt[0])
    world = GlobalSystem(network, law, COMM)
    world.matrix  # noqa: B018 -- assembled before the timings
    single = GlobalSystem(network, law, MPI.COMM_SELF) if COMM.Get_rank() == 0 else None
    if single is not None:
        single.matrix  # noqa: B018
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


def kernels(args):
    """Dense SPD solves of patch-like size: the kernel used vs numpy's stacked solvers."""
    import scipy.sparse as sp

    from granfem.solvers.patches import PatchMode, solve_patches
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
            csr = sp.block_diag(list(a), format="csr")
            rhs = b.transpose(1, 0, 2).reshape(2, -1)
            ptr = np.arange(batch + 1, dtype=np.int64) * k
            nodes = np.arange(batch * k, dtype=np.int64)
            out = np.zeros((batch, 2, 3))
            zeros = np.zeros(batch, dtype=np.int64)
            args_k = (ptr, nodes, np.zeros(batch * k, dtype=np.int64),
                      np.ones(batch, dtype=np.int64), 3, csr.indptr.astype(np.int32),
                      csr.indices.astype(np.int32), csr.data, rhs, int(PatchMode.CHOLESKY),
                      1e-10, out, zeros.copy(), zeros.copy(), np.zeros(batch), np.zeros(batch),
                      0)
            solve_patches(*args_k)
            t = time.perf_counter()
            solve_patches(*args_k)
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
    p = sub.add_parser("scaling", parents=[common])
    p.add_argument("--tile", type=int, default=5)
    p.add_argument("--orders", type=int, nargs="+", default=[2, 4, 6])
    p.add_argument("--repeat", type=int, default=3)
    p = sub.add_parser("filtering", parents=[common])
    p.add_argument("--orders", type=int, nargs="+", default=[1, 2, 3, 4])
    p.add_argument("--rcond", type=float, default=1e-10)
    p = sub.add_parser("kernels")
    p.add_argument("--sizes", type=int, nargs="+", default=[15, 45, 90, 225, 435])
    args = parser.parse_args()
    {"scaling": scaling, "filtering": filtering, "kernels": kernels}[args.command](args)


if __name__ == "__main__":
    main()
