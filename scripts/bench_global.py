"""Benchmark of the global solve: assembly, MUMPS factorisation and both solves (K and G
loadings), beside a bare MUMPS factorisation of the same pinned matrix.

    mpiexec -n 2 .venv/bin/python scripts/bench_global.py [--packing FILE] [--sizes 10000 50000]
            [--kt 0.5] [--repeat 3] [--ordering ICNTL7] [--json out.json]

N is scaled by tiling the packing k x k (its exact moduli do not change; the moduli are
printed as a check). Times are the best of --repeat runs, wall clock, on all ranks
(max over ranks). Run it once with -n 1 and once with -n 2 for the rank comparison. The
defaults measured are granfem's (solvers/global_solve.py: MUMPS Cholesky, its ordering by
rank count, one factorisation for both loadings, one BLAS thread per core share of a rank);
``--ordering`` sets MUMPS's ICNTL(7) of both factorisations instead (0 AMD, 2 AMF, 6 QAMD).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import petsc4py

petsc4py.init(sys.argv[:1])
from mpi4py import MPI  # noqa: E402
from petsc4py import PETSc  # noqa: E402

from granfem.dimension import dimension  # noqa: E402
from granfem.model.network import build_network  # noqa: E402
from granfem.moduli import evaluate  # noqa: E402
from granfem.packing.io import read_packing  # noqa: E402
from granfem.packing.lattice import perturbed_lattice  # noqa: E402
from granfem.packing.tiling import tile  # noqa: E402
from granfem.solvers.assembly import ContactLaw  # noqa: E402
from granfem.solvers.global_solve import (  # noqa: E402
    DEFAULTS,
    GlobalSolver,
    InsertedOptions,
    mumps_ordering,
)
from granfem.solvers.petsc import GlobalSystem  # noqa: E402
from granfem.solvers.threads import blas_threads, threads_per_rank  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
BARE_PREFIX = "bench_bare_"


def wall(comm, fn):
    comm.Barrier()
    t0 = time.perf_counter()
    out = fn()
    comm.Barrier()
    return comm.allreduce(time.perf_counter() - t0, op=MPI.MAX), out


def bare_factorisation(matrix, ordering: int):
    """The same MUMPS factorisation (type, ordering, BLAS threads) through a plain KSP,
    without granfem's set-up around it: the floor for our factorisation. The ordering goes
    in through the options database, as granfem's does (MUMPS reads ICNTL(7) at set-up)."""
    comm = matrix.getComm().tompi4py()
    scope = InsertedOptions(BARE_PREFIX, {"mat_mumps_icntl_7": ordering})
    scope.insert()
    ksp = PETSc.KSP().create(comm=matrix.getComm())
    try:
        ksp.setOptionsPrefix(BARE_PREFIX)
        ksp.setOperators(matrix)
        ksp.setType(DEFAULTS["ksp_type"])
        pc = ksp.getPC()
        pc.setType(DEFAULTS["pc_type"])
        pc.setFactorSolverType(DEFAULTS["pc_factor_mat_solver_type"])
        ksp.setFromOptions()
        with blas_threads(threads_per_rank(comm)):
            ksp.setUp()
    finally:
        ksp.destroy()
        scope.remove()


def one(base, k, kt, comm, ordering: int):
    packing = tile(base, k, k) if k > 1 else base
    t_network, network = wall(comm, lambda: build_network(packing))
    law = ContactLaw(1.0, kt)
    t_assembly, system = wall(comm, lambda: GlobalSystem(network, law, comm))
    t_matrix, _ = wall(comm, lambda: system.matrix)
    t_assembly += t_matrix
    options = {"mat_mumps_icntl_7": ordering}
    t_factor, solver = wall(comm, lambda: GlobalSolver(system, options=options))
    alphas = dimension(2).loadings
    t_solves, fields = wall(comm, lambda: {n: solver.solve(alphas[n])[0] for n in ("K", "G")})
    t_bare, _ = wall(comm, lambda: bare_factorisation(solver.matrix, ordering))
    response = evaluate(system, fields)
    row = {"N": network.n_nodes, "dofs": system.layout.n_dofs, "ranks": comm.Get_size(),
           "network_s": t_network, "assembly_s": t_assembly, "factor_s": t_factor,
           "solves_s": t_solves, "total_s": t_assembly + t_factor + t_solves,
           "bare_mumps_factor_s": t_bare, "K": response.stress_based.K,
           "G": response.stress_based.G}
    row["total_over_bare"] = row["total_s"] / t_bare
    solver.destroy()
    system.destroy()
    return row


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    default = ROOT / "inputs" / "packing_G408_N2000.h5"
    parser.add_argument("--packing", default=str(default) if default.exists() else None)
    parser.add_argument("--sizes", type=int, nargs="+", default=[10000, 50000, 200000])
    parser.add_argument("--kt", type=float, default=0.5)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--ordering", type=int, default=None,
                        help="MUMPS ICNTL(7) (default: granfem's, by rank count)")
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    comm = MPI.COMM_WORLD
    ordering = mumps_ordering(comm.Get_size()) if args.ordering is None else args.ordering
    base = read_packing(args.packing) if args.packing else perturbed_lattice(40, 50, seed=1)
    rows = []
    PETSc.Sys.Print(f"base packing: {args.packing or 'perturbed lattice 40x50'} "
                    f"({base.n_particles} disks), kt/kn = {args.kt}, {comm.Get_size()} rank(s), "
                    f"MUMPS ICNTL(7) = {ordering}")
    PETSc.Sys.Print(f"{'N':>8} {'dofs':>8} {'network':>8} {'assembly':>9} {'factor':>8} "
                    f"{'solves':>8} {'total':>8} {'bare':>8} {'tot/bare':>8}  K/kn, G/kn")
    for size in args.sizes:
        k = max(1, round((size / base.n_particles) ** 0.5))
        best = None
        for _ in range(args.repeat):
            row = one(base, k, args.kt, comm, ordering)
            best = row if best is None or row["total_s"] < best["total_s"] else best
        best["ordering"] = ordering
        rows.append(best)
        PETSc.Sys.Print(f"{best['N']:>8} {best['dofs']:>8} {best['network_s']:>8.3f} "
                        f"{best['assembly_s']:>9.3f} {best['factor_s']:>8.3f} "
                        f"{best['solves_s']:>8.3f} {best['total_s']:>8.3f} "
                        f"{best['bare_mumps_factor_s']:>8.3f} {best['total_over_bare']:>8.2f}  "
                        f"{best['K']:.6f}, {best['G']:.6f}")
    if args.json and comm.Get_rank() == 0:
        Path(args.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
