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
        from mpi4py import MPI

        from granfem.paper.command import main as paper
        from granfem.solvers.threads import limit_threads

        limit_threads()
        interrupts = Interrupts(MPI.COMM_WORLD)  # a Ctrl-C ends every scene's ranks too
        try:
            return paper(argv[1:])
        except KeyboardInterrupt:
            return interrupts.end()
        finally:
            interrupts.close()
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
        from granfem.solvers.threads import limit_threads
        from granfem.study import run

    comm = MPI.COMM_WORLD
    limit_threads()  # numba's layer, and numba and OpenBLAS threads per rank
    interrupts = Interrupts(comm)
    try:
        with phases("scene"):
            scene = agreed(comm, scenes.load, args.scene)
        run(scene, comm=comm, fresh=args.fresh, phases=phases)
    except GranfemError as exc:
        return fail(comm, f"granfem: error: {exc}", exc.collective)
    except KeyboardInterrupt:
        return interrupts.end()
    except Exception:  # a bug, not an input: its traceback, and no rank is left waiting
        import traceback

        traceback.print_exc()
        return fail(comm, f"granfem: internal error on rank {comm.Get_rank()} (traceback "
                          f"above)", collective=False)
    finally:
        interrupts.close()
    return 0


def fail(comm, message: str, collective: bool) -> int:
    """Print an error and end: once, with status 1 on every rank, when every rank met it;
    otherwise from the rank that met it, which then aborts the whole MPI job (the other
    ranks may be waiting for it in a collective call)."""
    if collective:
        if comm.Get_rank() == 0:
            print(message, file=sys.stderr)
        return 1
    from granfem.errors import abort

    abort(comm, message)
    return 1


INTERRUPTED = "granfem: interrupted; finished kt_over_kn values are saved"
INTERRUPT_GRACE_S = 2.0  # how long a rank has to end by its own KeyboardInterrupt
# The watcher: a small process (no MPI, no granfem) that reads the signal numbers Python's
# C-level handler writes to the wakeup pipe; after a SIGINT it gives the rank the grace to
# end, then ends it. It leaves when the pipe closes (the rank ended).
WATCHER = """
import os, select, signal, sys
signal.signal(signal.SIGINT, signal.SIG_IGN)
fd, pid, grace, message = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]), sys.argv[4]
while True:
    data = os.read(fd, 64)
    if not data:
        sys.exit(0)
    if signal.SIGINT in data:
        break
ready, _, _ = select.select([fd], [], [], grace)
while ready and os.read(fd, 64):
    ready, _, _ = select.select([fd], [], [], grace)
if not ready:
    sys.stderr.write(message + chr(10))
    sys.stderr.flush()
    os.kill(pid, signal.SIGKILL)
"""


class Interrupts:
    """SIGINT ends the whole run promptly, on whichever rank it arrives.

    Python turns SIGINT into KeyboardInterrupt only when the main thread next runs Python
    code, and a rank that ended alone would leave the others waiting for it forever. So the
    main thread's KeyboardInterrupt ends the job (:meth:`end`: ``MPI_Abort`` under MPI,
    status 130), and because a rank can stay in native code (a collective call waiting for
    the others, a factorisation; petsc4py holds the GIL there, so no thread of the rank can
    act), a watcher process woken by the signal itself (``signal.set_wakeup_fd``) kills a
    rank that has not ended within ``INTERRUPT_GRACE_S``; mpiexec then ends the others.
    Results already written stay (every write is atomic; the next run cleans up the run's
    own temporaries)."""

    def __init__(self, comm):
        import signal
        import subprocess
        import threading

        self.comm, self.ending, self._once = comm, threading.Event(), threading.Lock()
        self._watcher = None
        read, write = os.pipe()
        os.set_blocking(write, False)
        prefix = f"[rank {comm.Get_rank()}] " if comm.Get_size() > 1 else ""
        message = (f"{prefix}{INTERRUPTED} (this rank was inside a native call and is "
                   f"ended by a signal)")
        try:
            args = [str(read), str(os.getpid()), str(INTERRUPT_GRACE_S), message]
            self._watcher = subprocess.Popen([sys.executable, "-S", "-c", WATCHER, *args],
                                             pass_fds=(read,), stdin=subprocess.DEVNULL,
                                             start_new_session=True)
            signal.set_wakeup_fd(write, warn_on_full_buffer=False)
        except (OSError, ValueError):  # no process to spare, or not the main thread
            os.close(write)
            write = None
        finally:
            os.close(read)
        self._write = write  # open while the run lasts: its end tells the watcher to leave

    def close(self):
        """The run is over: the watcher leaves (its pipe closes)."""
        import signal

        if self._write is not None:
            signal.set_wakeup_fd(-1)
            os.close(self._write)
            self._write = None
        if self._watcher is not None:
            self._watcher.wait()

    def end(self) -> int:
        """Print the interruption once and end this rank, and the job under MPI (status 130).
        On one rank it returns 130."""
        with self._once:
            first = not self.ending.is_set()
            self.ending.set()
        if first:
            comm = self.comm
            prefix = f"[rank {comm.Get_rank()}] " if comm.Get_size() > 1 else ""
            print(prefix + INTERRUPTED, file=sys.stderr, flush=True)
            sys.stdout.flush()
            if comm.Get_size() > 1:
                comm.Abort(130)
        return 130
