"""BLAS threads per MPI rank.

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
