"""Command line: ``python -m granfem [SCENE.toml] [--fresh] [-granfem_global_... PETSc options]``.

PETSc options (any argument starting with a single '-' and not known here) go to
petsc4py.init when the global solve first loads PETSc (granfem.solvers.petsc; a run without
it never starts PETSc), so they override the scene's and the defaults."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

DEFAULT_SCENE = Path(__file__).resolve().parent.parent / "inputs" / "default.toml"

EPILOG = """\
scene format (TOML; every key optional except packing.file; unknown keys are errors):
{scene}

PETSc options (command line; they win over [solver] options and the defaults):
  -granfem_global_ksp_type preonly           global solve KSP (default preonly)
  -granfem_global_pc_type cholesky           (default cholesky, MUMPS LDL^T ordered by AMD
                                             on 1 rank, AMF on more; see
                                             -granfem_global_mat_mumps_icntl_7; lu also
                                             works, ~40 % slower)
  -granfem_global_pc_factor_mat_solver_type mumps   (default mumps; also superlu_dist,
                                             umfpack, petsc; MUMPS null pivots estimate
                                             the floppy modes of a mechanism)
  e.g. -granfem_global_ksp_type cg -granfem_global_pc_type gamg -granfem_global_ksp_rtol 1e-12
  A KSP that does not converge is an error. Other PETSc options (-log_view, ...) work too.

python -m granfem paper [--quick] [--out DIR]: the paper's figures and tables from the scenes
in inputs/paper/ (granfem.paper; python -m granfem paper --help).

outputs (in [output] dir): results.csv (one row per kt_over_kn, method, order, predictor,
stiffness; K, G, Y in units of kn; errors against the exact solve where it ran), results.json
(the same with tensors, residuals, diagnostics, what was modelled and skipped, and the
run's time from its process start by phase), scene.resolved.toml, and with output.xdmf the
XDMF + HDF5 fields. Run again to resume (finished rows are reused, new ones computed);
--fresh recomputes and moves another scene's results aside. Exit status 1 on any error,
with one line naming the file and the key.
"""


def parser() -> argparse.ArgumentParser:
    from granfem import scene

    p = argparse.ArgumentParser(
        prog="python -m granfem",
        description="Elastic moduli of a periodic 2D granular packing: the exact global solve, "
                    "the uniform-strain prediction (Eq. 21) and the sub-assembly method "
                    "(Kruyt, Agnolin, Luding & Rothenburg, JMPS).",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=EPILOG.format(scene=scene.describe()))
    p.add_argument("scene", nargs="?", default=str(DEFAULT_SCENE),
                   help=f"scene file (default: "
                        f"{DEFAULT_SCENE.relative_to(DEFAULT_SCENE.parents[1])})")
    p.add_argument("--fresh", action="store_true",
                   help="ignore results of a previous run in the output directory")
    return p


def main(argv: list[str] | None = None) -> int:
    from granfem.timing import Phases

    phases = Phases()
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["paper"]:  # the paper's figures and tables (granfem.paper.command)
        from granfem.paper.command import main as paper

        return paper(argv[1:])
    args, petsc_args = parser().parse_known_args(argv)
    unknown = [a for a in petsc_args if a.startswith("--")]
    if unknown:
        parser().error(f"unrecognized arguments: {' '.join(unknown)}")
    phases.since_start("startup")  # the interpreter, granfem.cli and the arguments
    # numpy advises the kernel to back large arrays with 2 MB pages; on this project's
    # VMs their first-touch faults made large numpy operations 4-5x slower (measured:
    # docs/benchmarks.md). Off unless the user's environment says otherwise.
    os.environ.setdefault("NUMPY_MADVISE_HUGEPAGE", "0")
    with phases("imports"):
        from granfem.solvers import petsc_command_line

        petsc_command_line([sys.argv[0]] + petsc_args)  # PETSc starts with the global solve
        from mpi4py import MPI

        from granfem import scene as scenes
        from granfem.errors import GranfemError, agreed
        from granfem.study import run

    comm = MPI.COMM_WORLD
    try:
        with phases("scene"):
            scene = agreed(comm, scenes.load, args.scene)
        run(scene, comm=comm, fresh=args.fresh, phases=phases)
    except GranfemError as exc:
        return fail(comm, f"granfem: error: {exc}", exc.collective)
    except KeyboardInterrupt:
        if comm.Get_rank() == 0:
            print("granfem: interrupted; finished kt_over_kn values are saved", file=sys.stderr)
        return 130
    except Exception:  # a bug, not an input: its traceback, and no rank is left waiting
        import traceback

        traceback.print_exc()
        return fail(comm, f"granfem: internal error on rank {comm.Get_rank()} (traceback "
                          f"above)", collective=False)
    return 0


def fail(comm, message: str, collective: bool) -> int:
    """Print an error and end: once, with status 1 on every rank, when every rank met it;
    otherwise from the rank that met it, which then aborts the whole MPI job (the other
    ranks may be waiting for it in a collective call)."""
    if collective:
        if comm.Get_rank() == 0:
            print(message, file=sys.stderr)
        return 1
    prefix = f"[rank {comm.Get_rank()}] " if comm.Get_size() > 1 else ""
    print(prefix + message, file=sys.stderr)
    if comm.Get_size() > 1:
        sys.stdout.flush()
        sys.stderr.flush()
        comm.Abort(1)
    return 1
