"""BLAS threads per rank: the rank's CPU affinity shared among the ranks of its node."""

import os

from mpi4py import MPI

from granfem.solvers.threads import blas_threads, threads_per_rank


def test_threads_per_rank_shares_the_affinity_among_the_ranks_on_the_node():
    comm = MPI.COMM_WORLD
    cores = len(os.sched_getaffinity(0))
    node = comm.Split_type(MPI.COMM_TYPE_SHARED)
    same = sum(1 for a in node.allgather(frozenset(os.sched_getaffinity(0)))
               if a == frozenset(os.sched_getaffinity(0)))
    node.Free()
    assert threads_per_rank(comm) == max(1, cores // same)


def test_blas_threads_restores_the_count():
    from granfem.solvers.threads import _openblas

    lib = _openblas()
    before = lib.openblas_get_num_threads() if lib else None
    with blas_threads(1):
        if lib:
            assert lib.openblas_get_num_threads() == 1
    if lib:
        assert lib.openblas_get_num_threads() == before
