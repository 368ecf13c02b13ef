"""The threads of a granfem process: numba's threading layer and thread count for the DEM's
threaded kernels, and BLAS threads per MPI rank.

numba's layer is chosen here, not left to numba's default order (TBB if ``libtbb12`` is
installed, as ParaView, VTK and Yade bring it on Debian; then OpenMP; then workqueue): the
DEM's step makes three short parallel regions, and TBB's workers, spinning in
``sched_yield``, stalled a 1,000-disk test for more than 17 minutes with another process on
one of two cores (issue 25). Measured on the threaded kernels at 8,000 disks on a loaded
2-core machine (docs/benchmarks.md, scripts/results/threading_layers_N8000.*): TBB stepped
4-10x slower than workqueue and its processes did not exit within 60-120 s after their work;
OpenMP, whose threads spin before they sleep, did not finish 1,100 steps in 60 s beside a busy
process; so :data:`NUMBA_LAYER`. numba starts its threads when the DEM's stepping kernel
loads (it holds the threaded path), in serial runs too: :mod:`granfem.generator.dem_parallel`
asks for the layer on import. A user's ``NUMBA_THREADING_LAYER`` wins.
:func:`threading_metadata` records the layer numba loaded and the thread counts.

Threads per rank: ranks x threads must not exceed the cores. :func:`cores_per_local_rank`
is the cores this process may run on shared among the ranks its MPI launcher started on the
node (from the launcher's environment: no collective call, so it also holds on rank 0 alone,
where the generator's DEM runs while the other ranks wait in MPI, polling a core each);
numba (:func:`numba_threads`, for the DEM) and OpenBLAS (:func:`limit_blas`) are held to it
unless the user's environment sets their counts (``NUMBA_NUM_THREADS``;
``OPENBLAS_NUM_THREADS``, ``OMP_NUM_THREADS``).

Debian's OpenBLAS (the one numpy, MUMPS and the native kernels share in this process)
starts one thread per core. Two ranks on two cores then run four BLAS threads and the
dense kernels of MUMPS's factorisation slow down instead of speeding up (measured in
scripts/bench_global.py). ``blas_threads`` holds OpenBLAS to a given count for a block of
work and restores it afterwards; ``threads_per_rank`` is the share of the cores one rank
of a communicator should use: the cores it may run on (its CPU affinity) shared among the
ranks of the same node that may run on the same cores.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import os
import sys

NUMBA_LAYER = "workqueue"  # numba's threading layer unless the user's environment names one
# the launchers' count of the ranks they started on this node (OpenMPI, MPICH/Hydra, Slurm)
LOCAL_RANKS_ENV = ("OMPI_COMM_WORLD_LOCAL_SIZE", "MPI_LOCALNRANKS", "SLURM_NTASKS_PER_NODE")
USER_BLAS_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")


@functools.cache
def _openblas():
    """The OpenBLAS already loaded in this process (numpy's, loaded on import), or None
    (another BLAS: left alone). Looked up once: it is called around every solve."""
    try:
        with open("/proc/self/maps") as maps:
            paths = {line.split()[-1] for line in maps if "openblas" in line and "/" in line}
    except OSError:
        return None
    for path in sorted(paths):
        try:
            lib = ctypes.CDLL(path)
            lib.openblas_get_num_threads.restype = ctypes.c_int
            return lib
        except (OSError, AttributeError):
            continue
    return None


def threads_per_rank(comm) -> int:
    """This rank's share of its cores: its CPU affinity divided among the ranks on the same
    node (an MPI shared-memory split) whose affinity is the same set (collective)."""
    from mpi4py import MPI

    try:
        mine = frozenset(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        mine = frozenset(range(os.cpu_count() or 1))
    node = comm.Split_type(MPI.COMM_TYPE_SHARED)
    try:
        sharing = sum(1 for other in node.allgather(mine) if other == mine)
    finally:
        node.Free()
    return max(1, len(mine) // max(sharing, 1))


@contextlib.contextmanager
def blas_threads(count: int):
    """Hold OpenBLAS to ``count`` threads inside the block."""
    lib = _openblas()
    if lib is None:
        yield
        return
    before = lib.openblas_get_num_threads()
    lib.openblas_set_num_threads(int(count))
    try:
        yield
    finally:
        lib.openblas_set_num_threads(before)


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def local_ranks() -> int:
    """Ranks the MPI launcher started on this node (1 outside a launcher)."""
    for name in LOCAL_RANKS_ENV:
        try:
            return max(1, int(os.environ[name].split("(")[0]))
        except (KeyError, ValueError):
            continue
    return 1


def cores_per_local_rank() -> int:
    """This process's share of its cores: its CPU affinity divided among the local ranks.
    Where the launcher binds each rank to cores of its own (OpenMPI does for 2 ranks) this
    counts low, never high: ranks x threads stay within the cores either way."""
    return max(1, _cores() // local_ranks())


def choose_numba_layer() -> str:
    """Ask numba for :data:`NUMBA_LAYER` unless the user's ``NUMBA_THREADING_LAYER`` names a
    layer; returns the layer asked for. numba reads it when it starts its threads (the first
    parallel call, or ``numba.set_num_threads``); afterwards this changes nothing. Also set
    in the environment: numba re-reads its configuration from there when a variable changes."""
    import numba

    layer = os.environ.setdefault("NUMBA_THREADING_LAYER", NUMBA_LAYER)
    numba.config.THREADING_LAYER = layer
    return layer


@functools.cache
def limit_blas() -> int | None:
    """Hold OpenBLAS to :func:`cores_per_local_rank` threads (outside the solves that set
    their own: :func:`blas_threads`) unless the user's environment sets its count; once per
    process. Returns OpenBLAS's count, or None where another BLAS is loaded."""
    lib = _openblas()
    if lib is None:
        return None
    if not any(name in os.environ for name in USER_BLAS_ENV):
        lib.openblas_set_num_threads(min(cores_per_local_rank(), lib.openblas_get_num_threads()))
    return lib.openblas_get_num_threads()


def numba_limit() -> int:
    """The most threads a numba parallel region may use here: :func:`cores_per_local_rank`,
    or numba's pool where the user's ``NUMBA_NUM_THREADS`` sized it."""
    import numba

    pool = int(numba.config.NUMBA_NUM_THREADS)
    return pool if "NUMBA_NUM_THREADS" in os.environ else min(pool, cores_per_local_rank())


def limit_threads() -> None:
    """A process's thread limits, at its start: OpenBLAS's (:func:`limit_blas`) and, if numba
    is loaded, its layer (numba itself is not imported for this: runs that never load it do
    not pay its import)."""
    limit_blas()
    if "numba" in sys.modules:
        choose_numba_layer()


def numba_threads(requested: int) -> int:
    """Set numba's thread count for a threaded DEM of ``requested`` blocks, its layer chosen
    first: at most :func:`numba_limit` (the blocks, and so the physics, stay ``requested``:
    only how many threads share them changes). Returns the count set."""
    import numba

    choose_numba_layer()
    limit_blas()
    count = max(1, min(int(requested), numba_limit()))
    numba.set_num_threads(count)
    return count


def numba_layer_in_use() -> str | None:
    """The threading layer numba loaded, or None before its first parallel call (or where
    numba is not loaded)."""
    numba = sys.modules.get("numba")
    if numba is None:
        return None
    try:
        return numba.threading_layer()
    except ValueError:  # "Threading layer is not initialized."
        return None


def threading_metadata() -> dict:
    """The threads of this process, for the results' metadata: numba's layer (the one it
    loaded, None if no parallel call ran; and the one asked for), its thread counts, the
    OpenBLAS configuration and thread count, the cores and the local ranks. numba's entries
    are None where this process never loaded numba."""
    numba = sys.modules.get("numba")
    layer = numba_layer_in_use()
    lib = _openblas()
    blas = None
    if lib is not None:
        lib.openblas_get_config.restype = ctypes.c_char_p
        blas = lib.openblas_get_config().decode(errors="replace").strip()
    return {"numba_threading_layer": layer,
            "numba_threading_layer_requested":
                str(numba.config.THREADING_LAYER) if numba else None,
            "numba_threads": numba.get_num_threads() if layer is not None else None,
            "numba_max_threads": int(numba.config.NUMBA_NUM_THREADS) if numba else None,
            "blas": blas, "blas_threads": lib.openblas_get_num_threads() if lib else None,
            "cores": _cores(), "local_ranks": local_ranks()}
